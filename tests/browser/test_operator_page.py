"""The operator page in headless Chromium against the real server and the MuJoCo adapter."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from tests.browser.harness import block_remote_requests, save_screenshot

pytestmark = pytest.mark.timeout(150)

# Key -> (robot axis, sign, DoF group index); see web_client/static/js/input.js KEY_BINDINGS.
KEY_D = ("KeyD", 1, +1, 0)  # +y, group "xy"
KEY_R = ("KeyR", 2, +1, 1)  # +z, group "z"


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str, page: Any = None) -> Any:
    """Poll ``predicate``; with ``page``, wait inside Playwright so its events keep flowing."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if page is not None:
            page.wait_for_timeout(50)
        else:
            time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def page_alpha(page: Any) -> list[float]:
    """The alpha the page shows in its bars (data-alpha of each row)."""
    values = page.eval_on_selector_all(
        "#alpha-bars .bar-row", "rows => rows.map(r => Number(r.dataset.alpha))"
    )
    return [float(v) for v in values]


def _alpha_above(page: Any, group: int, threshold: float) -> bool:
    return page_alpha(page)[group] > threshold


def claim(page: Any, timeout_ms: int = 30_000) -> None:
    page.click("#btn-claim")
    try:
        page.wait_for_selector('body[data-you-control="true"]', state="attached", timeout=timeout_ms)
    except Exception as exc:
        ack, error = page.text_content("#last-ack"), page.text_content("#last-error")
        raise AssertionError(f"claim not granted: ack {ack!r}, error {error!r}") from exc


def open_page(context: Any, url: str) -> tuple[Any, list[str]]:
    attempted = block_remote_requests(context)
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    page.wait_for_load_state("load")
    attempted.extend(f"page error: {e}" for e in errors)  # surfaced by the offline assertion
    return page, attempted


def test_page_loads_offline_and_connects_with_a_token(live: Any, context: Any) -> None:
    # Without the 3D view: software WebGL in headless Chromium is slow on a small CI machine;
    # test_the_3d_view_receives_scene_updates loads it (and checks it stays offline too).
    page, attempted = open_page(context, live.operator_url())
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=10_000)
    first = int(
        wait_until(
            lambda: page.text_content("#val-tick") not in ("–", None) and page.text_content("#val-tick"),
            20,  # generous: headless Chromium is starved on a loaded 2-core machine
            "a snapshot",
        )
    )
    wait_until(lambda: int(page.text_content("#val-tick") or 0) > first + 5, 20, "snapshots streaming")
    assert page.is_hidden("#refused-banner")
    assert page.is_hidden("#token-missing")
    assert page.text_content("#groups-legend") == "xy / z / rot"
    page.wait_for_timeout(500)
    assert attempted == [], f"the page tried to leave the machine: {attempted}"


@pytest.mark.parametrize("token", ["", "not-a-valid-token"])
def test_page_is_refused_without_a_valid_token(live: Any, context: Any, token: str) -> None:
    page, attempted = open_page(
        context, live.operator_url(token=token) if token else f"{live.base_url}/?scene=off"
    )
    page.wait_for_selector('#conn-status[data-state="refused"]', timeout=10_000)
    assert page.get_attribute("#last-error", "data-code") == "unauthorized"
    assert page.is_visible("#refused-banner")
    assert page.is_visible("#token-missing") == (token == "")
    assert page.text_content("#val-tick") == "–"
    assert attempted == []


def _hold_key(
    page: Any, live: Any, key: tuple[str, int, int, int], hold_s: float
) -> tuple[npt.NDArray[np.float64], list[float]]:
    code, axis, sign, group = key
    start = np.array(live.station.snapshot().ee_position)
    page.keyboard.down(code)
    try:
        alphas = wait_until(
            lambda: (a := page_alpha(page)) and a[group] < 0.2 and a,
            3.0,
            f"alpha of group {group} falling while {code} is held",
        )
        page.wait_for_timeout(int(hold_s * 1000))
        alphas = page_alpha(page)
        snapshot = live.station.snapshot()
        assert snapshot.intervening[group], snapshot
        assert snapshot.human_command[axis] == pytest.approx(sign * 1.0)
    finally:
        page.keyboard.up(code)
    moved = np.array(live.station.snapshot().ee_position) - start
    return moved, alphas


def test_held_keys_move_the_end_effector_and_lower_alpha_of_their_group(
    live: Any, context: Any, artifacts: Path
) -> None:
    page, attempted = open_page(context, live.operator_url())
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=10_000)
    claim(page)
    page.click("#btn-start")
    page.wait_for_selector('body[data-episode="running"]', state="attached", timeout=30_000)
    assert page.is_disabled("#btn-start") and page.is_enabled("#btn-stop")
    wait_until(lambda: not live.station.snapshot().holding, 10, "the policy's first chunk")
    page.wait_for_timeout(300)
    assert all(a > 0.95 for a in page_alpha(page)), "no intervention yet: the policy holds every group"

    for key in (KEY_D, KEY_R):
        _, axis, sign, group = key
        moved, alphas = _hold_key(page, live, key, hold_s=0.8)
        assert sign * moved[axis] > 0.03, f"{key[0]} moved the end effector by {moved} m"
        others = [i for i in range(3) if i != axis]
        assert np.all(np.abs(moved[others]) < 0.5 * abs(moved[axis])), moved
        assert alphas[group] < 0.2, alphas
        assert all(a > 0.9 for g, a in enumerate(alphas) if g != group), alphas
        # Releasing the key ends the intervention: alpha returns to 1, the arm stops.
        wait_until(lambda: not any(live.station.snapshot().intervening), 2.0, "the intervention to end")
        wait_until(partial(_alpha_above, page, group, 0.95), 2.0, "alpha back near 1 on the page")
        rest = np.array(live.station.snapshot().ee_position)
        page.wait_for_timeout(400)
        drift = np.linalg.norm(np.array(live.station.snapshot().ee_position) - rest)
        assert drift < 0.02, f"the arm kept moving {drift:.3f} m after the key was released"

    page.keyboard.down("KeyD")
    page.wait_for_timeout(300)
    save_screenshot(page, artifacts / "operator_page.png")
    page.keyboard.up("KeyD")
    page.click("#btn-stop")
    page.wait_for_selector('body[data-episode="idle"]', state="attached", timeout=10_000)
    assert page.is_enabled("#btn-start") and page.is_disabled("#btn-stop")
    page.click("#btn-release")
    page.wait_for_selector('body[data-you-control="false"]', state="attached", timeout=5_000)
    assert attempted == []


def test_losing_focus_sends_a_zero_command(live: Any, context: Any) -> None:
    page, _ = open_page(context, live.operator_url())
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=10_000)
    claim(page)
    page.keyboard.down("KeyW")
    wait_until(lambda: page.evaluate("blendagger.command.twist[0]") == -1, 2, "the held key in the command")
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    assert page.evaluate("blendagger.command.twist") == [0, 0, 0, 0, 0, 0]
    wait_until(
        lambda: list(live.station.sessions.latest_input(time.monotonic()).value.twist) == [0.0] * 6,
        2,
        "zero at the station",
    )
    page.click("#btn-release")


def test_the_3d_view_receives_scene_updates(live: Any, browser: Any, context: Any, artifacts: Path) -> None:
    view = live.scene_view
    assert view is not None, "the app did not start the 3D view"
    # An operator (a page without the 3D view) intervenes, so the view shows the arrows (the
    # screenshot's; whether this page keeps focus once the viewer opens is up to the browser).
    operator, _ = open_page(context, live.operator_url())
    operator.wait_for_selector('#conn-status[data-state="open"]', timeout=10_000)
    claim(operator)
    operator.click("#btn-start")
    operator.wait_for_selector('body[data-episode="running"]', state="attached", timeout=30_000)
    operator.keyboard.down("KeyD")
    # A small window: headless Chromium renders WebGL in software, its cost grows with pixels.
    viewer_context = browser.new_context(viewport={"width": 1100, "height": 640})
    try:
        attempted = block_remote_requests(viewer_context)
        page = viewer_context.new_page()
        frames: list[int] = []

        def on_socket(ws: Any) -> None:
            if f":{view.port}" in ws.url:
                ws.on("framereceived", lambda payload: frames.append(len(payload)))

        page.on("websocket", on_socket)
        page.goto(live.operator_url(token=live.new_operator_token(), scene=live.scene_url()))
        page.wait_for_selector("#scene-frame:not([hidden])", state="attached", timeout=20_000)
        rendered = view.frames_rendered
        wait_until(lambda: len(frames) > 30, 60, "scene update frames in the iframe's websocket", page)
        # The view renders at most 30 Hz from its own thread: give it time rather than sample once.
        wait_until(lambda: view.frames_rendered > rendered, 30, "the 3D view rendering new frames", page)
        assert view.n_clients >= 1
        save_screenshot(page, artifacts / "operator_page_3d.png")
        assert attempted == [], f"the 3D view tried to leave the machine: {attempted}"
    finally:
        viewer_context.close()
        operator.keyboard.up("KeyD")
        # Through the page's link, not its buttons: a busy renderer must not fail the cleanup.
        operator.evaluate("blendagger.link.sendCommand('stop_episode')")
        operator.evaluate("blendagger.link.sendCommand('release')")
        wait_until(lambda: live.station.snapshot().episode_state == "idle", 20, "the episode to stop")
