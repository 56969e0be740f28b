"""Fixtures for the robot adapter tests. ``--xarm-ip`` is registered in ``tests/conftest.py``:
``pytest -m hardware --xarm-ip=192.168.1.xxx`` or ``BLENDAGGER_XARM_IP=... pytest -m hardware``.
"""

from __future__ import annotations

import os

import pytest

from tests.conftest import XARM_IP_ENV


@pytest.fixture
def xarm_ip(request: pytest.FixtureRequest) -> str:
    """The real arm's address from ``--xarm-ip`` or ``$BLENDAGGER_XARM_IP``; skips without one."""
    try:
        address = request.config.getoption("--xarm-ip")
    except ValueError:  # the option was not registered (this file was not an initial conftest)
        address = None
    address = address or os.environ.get(XARM_IP_ENV)
    if not address:
        pytest.skip(f"no xArm address: pass --xarm-ip=ADDRESS or set {XARM_IP_ENV} to run this test")
    return str(address)
