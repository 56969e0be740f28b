"""Suite-wide pytest options.

``--xarm-ip`` (or ``$BLENDAGGER_XARM_IP``) names a real UFACTORY xArm for the tests marked
``hardware``: ``pytest -m hardware --xarm-ip=192.168.1.xxx``. Registered here, at the top
level, so it works whatever paths are given on the command line.
"""

from __future__ import annotations

import pytest

XARM_IP_ENV = "BLENDAGGER_XARM_IP"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--xarm-ip",
        default=None,
        help=f"address of a real UFACTORY xArm for tests marked hardware (or set {XARM_IP_ENV})",
    )
