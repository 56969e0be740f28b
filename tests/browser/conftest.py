"""Fixtures of the browser tests: one live server and one headless Chromium per session.

The tests skip, saying why, when Playwright or Debian's chromium is missing (``./dev test``
installs chromium where it can: ``apt-get install -y chromium``).
"""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser.harness import chromium_path

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "browser"


def _skip_reason() -> str | None:
    if importlib.util.find_spec("playwright") is None:
        return "the playwright package is not installed (pip install playwright; no browser download needed)"
    if chromium_path() is None:
        return "Debian's chromium is not installed (apt-get install -y chromium)"
    if importlib.util.find_spec("robosuite") is None:
        return "robosuite is not installed (the MuJoCo adapter needs it)"
    return None


# Package scope, not session: the live server (a real-time MuJoCo station, its worker and the
# viser view) must stop when the browser tests end, or its 30 Hz loop and render thread keep
# competing for the CPUs and the GIL with every later test (a timing-sensitive integration test
# once starved behind it on a loaded 2-core machine).
@pytest.fixture(scope="package")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from tests.browser.harness import live_server

    with live_server(tmp_path_factory.mktemp("browser-var")) as server:
        yield server


@pytest.fixture(scope="package")
def headless_chromium() -> Iterator[Any]:
    """The one Chromium of the package: Playwright's sync API allows one instance per thread, so
    every module's browser comes from here (a second ``sync_playwright`` fails inside the first)."""
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    from tests.browser.harness import chromium

    with chromium() as b:
        yield b


@pytest.fixture(scope="package")
def browser(live: Any, headless_chromium: Any) -> Any:
    return headless_chromium


@pytest.fixture
def context(browser: Any) -> Iterator[Any]:
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    try:
        yield ctx
    finally:
        ctx.close()


@pytest.fixture
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
