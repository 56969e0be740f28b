"""Suite-wide pytest options.

``--station FILE`` (or ``$BLENDAGGER_STATION``) names the station file of a real robot for the
tests marked ``hardware`` (``tests/hardware/``): ``pytest -m hardware --station lab_xarm.toml``.
It replaces the former ``--xarm-ip``: the file carries the arm's address and also the fence,
speed caps and gripper the hardware tests must respect. Registered here, at the top level, so it
works whatever paths are given on the command line.
"""

from __future__ import annotations

import pytest

STATION_ENV = "BLENDAGGER_STATION"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--station",
        default=None,
        metavar="FILE",
        help=f"station file of a real robot for the tests marked hardware (or set {STATION_ENV})",
    )
