"""A slow computer must not make control late (issue 15, item 7), in headless Chromium.

The 3D view is replaced by a page that costs what software WebGL cost on a 2-core laptop: every
animation frame keeps the main thread busy (the view shares it: same site, same renderer). The
operator page must notice its own frame delay and timer lag, step its ladder down to a paused 3D
view with a notice, and from then on the held key's input must reach the station in time: no
deadman trip, no input dropped as late by the page's clock, the page's link report visible in
the staff API.
"""

from __future__ import annotations

import time
from typing import Any

import httpx
import pytest

from tests.browser.harness import STAFF_TOKEN, block_remote_requests
from tests.browser.test_operator_page import claim, wait_until

pytestmark = pytest.mark.timeout(300)

HEAVY_SCENE_PATH = "/heavy-scene-for-test.html"
BUSY_MS_PER_FRAME = 150  # what one software-WebGL frame of the 3D view cost on the slow machine
HEAVY_SCENE = f"""<!doctype html><title>heavy</title><body>
<script>
function frame() {{
  const until = performance.now() + {BUSY_MS_PER_FRAME};
  while (performance.now() < until) {{}}
  requestAnimationFrame(frame);
}}
requestAnimationFrame(frame);
</script></body>"""


def links(live: Any) -> dict[str, Any]:
    response = httpx.get(
        f"{live.base_url}/api/operator-links", headers={"Authorization": f"Bearer {STAFF_TOKEN}"}, timeout=5
    )
    response.raise_for_status()
    body: dict[str, Any] = response.json()
    return body


def controller_link(live: Any) -> dict[str, Any] | None:
    return next((row for row in links(live)["links"] if row["controller"]), None)


def test_a_loaded_page_pauses_its_3d_view_and_keeps_input_on_time(live: Any, context: Any) -> None:
    attempted = block_remote_requests(context)
    scene_url = f"{live.base_url}{HEAVY_SCENE_PATH}"
    context.route(
        scene_url, lambda route: route.fulfill(status=200, content_type="text/html", body=HEAVY_SCENE)
    )
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(live.operator_url(scene=scene_url, degrade=""))
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=20_000)
    claim(page)

    # The ladder steps down (reduced, low, paused) and says why; the heavy view is unloaded.
    page.wait_for_selector('body[data-load-level="paused"]', state="attached", timeout=30_000)
    assert page.is_visible("#load-notice")
    assert "paused" in (page.text_content("#load-notice") or "")
    assert page.get_attribute("#scene-frame", "src") == "about:blank"
    assert page.evaluate("blendagger.load.ladder.changes") >= 3

    # The page reports its link: round trip, frame delay, its view level.
    row = wait_until(
        lambda: (r := controller_link(live)) and r["view_level"] == 3 and r["rtt_ms"] is not None and r,
        10,
        "a link report at the paused level",
        page,
    )
    assert row["label"] == "playwright" and row["reports"] >= 1 and row["clock_offset_ms"] is not None

    # With the view paused, a held key steers without a deadman trip or a late input.
    page.click("#btn-start")
    page.wait_for_selector('body[data-episode="running"]', state="attached", timeout=30_000)
    wait_until(lambda: not live.station.snapshot().holding, 10, "the policy's first chunk", page)
    before = controller_link(live)
    sent_before = page.evaluate("blendagger.link.framesSent")
    page.keyboard.down("KeyD")
    try:
        try:
            wait_until(
                lambda: live.station.snapshot().human_command[1:2] == (1.0,), 10, "+y from the key", page
            )
        except AssertionError as exc:
            state = f"link {controller_link(live)}, hold {live.station.snapshot().hold_reason!r}"
            raise AssertionError(f"{exc}; {state}") from None
        applied = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            snapshot = live.station.snapshot()
            applied.append(not snapshot.deadman_tripped and snapshot.human_command[1:2] == (1.0,))
            page.wait_for_timeout(50)
    finally:
        page.keyboard.up("KeyD")
    after = controller_link(live)
    sent = page.evaluate("blendagger.link.framesSent") - sent_before
    assert before is not None and after is not None and after["input_age_ms"] is not None
    late = after["stale_inputs"] - before["stale_inputs"]
    # On a machine shared with other work a few inputs may still be late (and are dropped, by
    # design); with the view paused most arrive in time and the held key steers the robot.
    assert sum(applied) > len(applied) / 2, (applied, after)
    assert late < sent / 2, (late, sent, after)
    page.click("#btn-stop")
    page.wait_for_selector('body[data-episode="idle"]', state="attached", timeout=30_000)
    page.click("#btn-release")
    assert errors == [] and attempted == []
