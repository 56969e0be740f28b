"""Fixtures of the hardware tests: the station file named by ``--station FILE`` (or
``$BLENDAGGER_STATION``), its ``[xarm]`` config. Without one every hardware test is skipped and
says how to run it. ``adapter = "xarm_fake"`` runs the same tests on the SDK fake: a dry run of
the tests themselves, no arm needed (``pytest -m hardware --station examples/stations/xarm_fake.toml``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from robot_adapters.xarm_config import XArmConfig
from server.cli.station_build import xarm_config
from server.cli.station_file import StationFileError, load_station_file
from server.cli.station_setup import StationSetup
from tests.conftest import STATION_ENV

HOW = "pytest -m hardware --station FILE (a station file with adapter = 'xarm'; see docs/robot-bringup.md)"


@pytest.fixture(scope="session")
def hardware_station(request: pytest.FixtureRequest) -> StationSetup:
    """The checked station setup of ``--station``; skips without one, fails on a bad file."""
    value = request.config.getoption("--station") or os.environ.get(STATION_ENV)
    if not value:
        pytest.skip(f"no station file: run {HOW}, or set {STATION_ENV}")
    try:
        setup = load_station_file(Path(value))
    except StationFileError as exc:
        pytest.fail(str(exc), pytrace=False)
    if setup.adapter not in ("xarm", "xarm_fake"):
        pytest.skip(f"{value}: adapter {setup.adapter!r}: the hardware tests drive an xArm; run {HOW}")
    return setup


@pytest.fixture
def arm_config(hardware_station: StationSetup) -> XArmConfig:
    """The station's ``[xarm]`` config (a fresh SDK fake per test for ``xarm_fake``)."""
    return xarm_config(hardware_station)
