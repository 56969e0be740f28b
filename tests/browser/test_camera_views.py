"""The operator page's camera views and its WebXR controller, in headless Chromium.

Against the real server of ``examples/stations/xarm_fake.toml`` (xArm adapter on the SDK fake, two
fake 128x128 cameras; ``tests/browser/camera_harness.py``). The fake cameras write their frame
number into their pixels, so the test reads the image the page shows back from its ``<img>``
and checks that it is the frame the page says, and that it changes. A WebXR device is faked
with an init script (``navigator.xr`` with one tracked controller whose grip pose and buttons
the test sets), as the device tests fake WebHID and the Gamepad API.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robot_adapters.cameras import read_stamp
from tests.browser.conftest import ARTIFACTS, _skip_reason
from tests.browser.harness import save_screenshot
from tests.browser.test_operator_page import claim, open_page, wait_until

pytestmark = pytest.mark.timeout(180)

DEADZONE = 0.08  # input.js DEFAULT_SETTINGS.deadzone


def shaped(value: float) -> float:
    """What the page's deadzone makes of an axis value (input.js applyDeadzone)."""
    return float(np.sign(value) * min(1.0, (abs(value) - DEADZONE) / (1 - DEADZONE)))


@pytest.fixture(scope="module")
def cam_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    from tests.browser.camera_harness import camera_server

    with camera_server(tmp_path_factory.mktemp("camera-browser")) as server:
        yield server


@pytest.fixture(scope="module")
def cam_browser(cam_server: Any, headless_chromium: Any) -> Any:
    return headless_chromium


@pytest.fixture
def cam_context(cam_browser: Any) -> Iterator[Any]:
    context = cam_browser.new_context(viewport={"width": 1400, "height": 900})
    try:
        yield context
    finally:
        context.close()


SHOWN_IMAGE = """(name) => {
  const tile = document.querySelector(`.camera-tile[data-camera="${name}"]`);
  const img = tile && tile.querySelector("img");
  if (!img || !img.naturalWidth) return null;
  const canvas = document.createElement("canvas");
  canvas.width = img.naturalWidth;
  canvas.height = img.naturalHeight;
  const ctx = canvas.getContext("2d");
  ctx.drawImage(img, 0, 0);
  const rgba = ctx.getImageData(0, 0, canvas.width, canvas.height).data;
  const index = Number(tile.dataset.index);
  return { index, width: canvas.width, height: canvas.height, rgba: Array.from(rgba) };
}"""


def shown_frame(page: Any, camera: str) -> tuple[int, int]:
    """(the shown frame's capture index, the exposure number read from the pixels it shows)."""
    shown = page.evaluate(SHOWN_IMAGE, camera)
    assert shown is not None, f"the page shows no image of camera {camera}"
    rgba = np.array(shown["rgba"], dtype=np.uint8).reshape(shown["height"], shown["width"], 4)
    return int(shown["index"]), read_stamp(np.ascontiguousarray(rgba[..., :3])).number


def tile(page: Any, camera: str) -> dict[str, str]:
    value: dict[str, str] = page.evaluate(
        """(name) => {
          const t = document.querySelector(`.camera-tile[data-camera="${name}"]`);
          if (!t) return null;
          const text = (selector) => t.querySelector(selector).textContent;
          return { kind: t.dataset.kind || "", overlay: text(".camera-overlay"),
                   frames: t.dataset.frames || "0", age: text(".camera-age") };
        }""",
        camera,
    )
    return value


def test_both_camera_views_appear_and_show_new_frames(cam_server: Any, cam_context: Any) -> None:
    page, attempted = open_page(cam_context, cam_server.operator_url())
    page.wait_for_selector("#camera-card:not([hidden])", timeout=15_000)
    assert page.eval_on_selector_all(".camera-tile", "ts => ts.map(t => t.dataset.camera)") == [
        "external",
        "wrist",
    ]
    for camera in ("external", "wrist"):
        wait_until(lambda c=camera: tile(page, c)["kind"] == "live", 15, f"camera {camera} live", page)
    first = {camera: shown_frame(page, camera) for camera in ("external", "wrist")}
    frames_before = {camera: int(tile(page, camera)["frames"]) for camera in ("external", "wrist")}
    page.wait_for_timeout(1500)
    for camera in ("external", "wrist"):
        # The capture index counts frames taken; the stamp counts exposures (some are never read).
        index, number = shown_frame(page, camera)
        assert index > first[camera][0], f"camera {camera} did not update: {first[camera][0]} -> {index}"
        assert number - first[camera][1] >= index - first[camera][0], (first[camera], (index, number))
        shown = int(tile(page, camera)["frames"]) - frames_before[camera]
        assert shown >= 5, f"camera {camera}: {shown} frames in 1.5 s"  # a liveness bound, not a rate
        assert re.fullmatch(r"age \d+ ms", tile(page, camera)["age"]), tile(page, camera)
    save_screenshot(page, ARTIFACTS / "operator_cameras.png")
    assert attempted == [], f"the page tried to leave the machine: {attempted}"


def test_a_paused_camera_shows_stale_and_the_robot_holds(cam_server: Any, cam_context: Any) -> None:
    station = cam_server.station
    wrist, external = cam_server.sources["wrist"], cam_server.sources["external"]
    page, _ = open_page(cam_context, cam_server.operator_url())
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=15_000)
    claim(page)
    page.click("#btn-start")
    page.wait_for_selector('body[data-episode="running"]', state="attached", timeout=30_000)
    try:
        wait_until(lambda: not station.snapshot().holding, 15, "the robot moving under the policy", page)
        wait_until(lambda: tile(page, "wrist")["kind"] == "live", 15, "the wrist camera live", page)
        wrist.pause()  # the camera freezes mid-episode
        wait_until(lambda: tile(page, "wrist")["kind"] == "stale", 10, "the wrist view stale", page)
        overlay = tile(page, "wrist")["overlay"]
        assert re.fullmatch(r"STALE \d+\.\d s", overlay), overlay
        snapshot = wait_until(lambda: (s := station.snapshot()).holding and s, 5, "the station holding", page)
        assert "wrist" in snapshot.hold_reason, snapshot.hold_reason
        page.wait_for_selector("#hold-banner:not([hidden])", timeout=5_000)
        assert "wrist" in (page.text_content("#hold-banner") or "")
        assert tile(page, "external")["kind"] == "live"  # only the frozen camera is marked
        page.wait_for_timeout(700)
        later = tile(page, "wrist")["overlay"]
        assert float(later.split()[1]) >= float(overlay.split()[1]) + 0.4, (overlay, later)  # the age grows
        save_screenshot(page, ARTIFACTS / "operator_camera_stale.png")
        wrist.resume()
        wait_until(lambda: tile(page, "wrist")["kind"] == "live", 10, "the wrist view live again", page)
        wait_until(lambda: not station.snapshot().holding, 10, "control resumed", page)

        external.fail("unplugged by the test")
        wait_until(lambda: tile(page, "external")["kind"] == "lost", 10, "the external view lost", page)
        assert tile(page, "external")["overlay"] == "LOST"
        assert "unplugged by the test" in tile(page, "external")["age"]
        wait_until(lambda: station.snapshot().holding, 5, "the station holding for the lost camera", page)
        external.recover()
        wait_until(lambda: tile(page, "external")["kind"] == "live", 15, "the external view back", page)
    finally:
        wrist.resume()
        external.recover()
        page.evaluate("blendagger.link.sendCommand('stop_episode')")
        wait_until(lambda: station.snapshot().episode_state == "idle", 20, "the episode to stop", page)
        page.evaluate("blendagger.link.sendCommand('release')")


# ----------------------------------------------------------------------------------- WebXR

FAKE_XR = """
(() => {
  const buttons = Array.from({ length: 6 }, () => ({ pressed: false, touched: false, value: 0 }));
  const pose = { position: [0, 1.2, -0.3], orientation: [0, 0, 0, 1] };
  const gripSpace = { kind: "grip" };
  const source = {
    handedness: "right", targetRayMode: "tracked-pointer", gripSpace, targetRaySpace: {},
    profiles: ["test-controller"],
    gamepad: { mapping: "xr-standard", buttons, axes: [0, 0, 0, 0] },
  };
  const xr = { session: null, frames: 0 };
  window.__xr = xr;
  xr.set = (position, orientation, held) => {
    pose.position = position;
    pose.orientation = orientation;
    for (let i = 0; i < buttons.length; i++) {
      const on = held.includes(i);
      buttons[i] = { pressed: on, touched: on, value: on ? 1 : 0 };
    }
  };
  xr.blur = () => {
    xr.session.visibilityState = "visible-blurred";
    xr.session.dispatchEvent(new Event("visibilitychange"));
  };
  class FakeSession extends EventTarget {
    constructor(mode) {
      super();
      this.mode = mode;
      this.inputSources = [source];
      this.visibilityState = "visible";
      this.renderState = { baseLayer: null };
      this.ended = false;
    }
    updateRenderState(state) { Object.assign(this.renderState, state); }
    async requestReferenceSpace(kind) {
      if (xr.noSpaces) throw new Error(`no ${kind} space in this test`);
      return { kind };
    }
    requestAnimationFrame(callback) {
      if (this.ended) return 0;
      return setTimeout(() => {
        xr.frames += 1;
        const [x, y, z] = pose.position;
        const [qx, qy, qz, qw] = pose.orientation;
        const transform = { position: { x, y, z, w: 1 }, orientation: { x: qx, y: qy, z: qz, w: qw } };
        callback(performance.now(), {
          session: this,
          getPose: (space) => (space === gripSpace ? { emulatedPosition: false, transform } : null),
        });
      }, 11);
    }
    async end() { this.ended = true; this.dispatchEvent(new Event("end")); }
  }
  window.XRWebGLLayer = class {
    constructor(session, gl) { this.session = session; this.framebuffer = null; }
  };
  Object.defineProperty(navigator, "xr", { configurable: true, value: {
    async isSessionSupported(mode) { return mode === "immersive-vr"; },
    async requestSession(mode) { xr.session = new FakeSession(mode); return xr.session; },
  } });
})();
"""

NO_XR = "Object.defineProperty(navigator, 'xr', { configurable: true, value: undefined });"
GRIP, TRIGGER = 1, 0  # xr-standard button indices
ANCHOR = [0.0, 1.2, -0.3]


def _station_twist(server: Any) -> list[float]:
    import time

    view = server.station.sessions.latest_input(time.monotonic())
    return [] if view.value is None else [float(v) for v in view.value.twist]


def _wait_xr_frames(page: Any, n: int = 3) -> None:
    """Let the page's XR frame loop read the pose just set (a few XR frames)."""
    page.wait_for_function(f"__xr.frames >= {int(page.evaluate('__xr.frames')) + n}")


def _set_xr(page: Any, position: list[float], orientation: list[float], held: list[int]) -> None:
    page.evaluate("([p, q, h]) => __xr.set(p, q, h)", [position, orientation, held])


def test_the_device_picker_lists_vr_only_where_the_browser_has_webxr(
    cam_server: Any, cam_context: Any
) -> None:
    cam_context.add_init_script(NO_XR)
    page, _ = open_page(cam_context, cam_server.operator_url())
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=15_000)
    assert page.is_hidden("#xr-row") and page.is_hidden("#btn-xr")


def test_a_vr_controller_sends_input_only_while_its_grip_is_held(cam_server: Any, cam_context: Any) -> None:
    cam_context.add_init_script(FAKE_XR)
    page, attempted = open_page(cam_context, cam_server.operator_url())
    page.wait_for_selector("#xr-row:not([hidden])", timeout=15_000)
    assert page.is_visible("#btn-xr")
    page.wait_for_selector('#conn-status[data-state="open"]', timeout=15_000)
    claim(page)
    try:
        page.click("#btn-xr")
        page.wait_for_function("document.getElementById('dev-xr').textContent.includes('right controller')")
        assert "immersive-vr" in (page.text_content("#dev-xr") or "")
        _set_xr(page, [0.0, 1.2, -0.25], [0, 0, 0, 1], [])  # moving without the grip: nothing
        page.wait_for_function("__xr.frames > 5")
        page.wait_for_timeout(100)
        assert page.evaluate("blendagger.command.twist") == [0, 0, 0, 0, 0, 0]

        _set_xr(page, ANCHOR, [0, 0, 0, 1], [GRIP])  # pressed here: the anchor
        _wait_xr_frames(page)
        _set_xr(page, [0.0, 1.2, -0.25], [0, 0, 0, 1], [GRIP, TRIGGER])  # 5 cm toward the user
        page.wait_for_function("blendagger.command.twist[0] > 0.1", timeout=5_000)
        command = page.evaluate("({...blendagger.command})")
        assert command["twist"][0] == pytest.approx(shaped(0.5), abs=1e-6)
        assert command["twist"][1:] == [0, 0, 0, 0, 0]
        assert (command["gripper"], command["gripperActive"]) == (1, True)
        wait_until(
            lambda: (t := _station_twist(cam_server)) and abs(t[0] - shaped(0.5)) < 1e-6,
            5,
            "the VR input at the station",
            page,
        )
        yaw = [0.0, float(np.sin(0.125)), 0.0, float(np.cos(0.125))]  # 0.25 rad about XR +y (up)
        _set_xr(page, ANCHOR, yaw, [GRIP])
        page.wait_for_function("blendagger.command.twist[5] > 0.1", timeout=5_000)
        assert page.evaluate("blendagger.command.twist[5]") == pytest.approx(shaped(0.5), abs=1e-6)

        page.evaluate("window.dispatchEvent(new Event('blur'))")  # the headset has the focus now
        page.wait_for_timeout(100)
        assert page.evaluate("blendagger.command.twist[5]") == pytest.approx(shaped(0.5), abs=1e-6)

        _set_xr(page, [0.0, 1.2, -0.25], yaw, [])  # grip released: zero at once
        page.wait_for_function("blendagger.command.twist.every((v) => v === 0)", timeout=5_000)
        wait_until(lambda: _station_twist(cam_server) == [0.0] * 6, 5, "zero at the station", page)

        _set_xr(page, ANCHOR, [0, 0, 0, 1], [GRIP])  # pressed again: a new anchor
        _wait_xr_frames(page)
        _set_xr(page, [0.05, 1.2, -0.3], [0, 0, 0, 1], [GRIP])  # right: robot +y
        page.wait_for_function("blendagger.command.twist[1] > 0.1", timeout=5_000)
        page.evaluate("__xr.blur()")  # the headset shows its system menu: the session is not visible
        page.wait_for_function("blendagger.command.twist.every((v) => v === 0)", timeout=5_000)

        page.click("#btn-xr")  # stop
        page.wait_for_function("document.getElementById('dev-xr').textContent === 'not started'")
    finally:
        page.evaluate("blendagger.link.sendCommand('release')")
    assert attempted == [], f"the page tried to leave the machine: {attempted}"


def test_a_vr_session_that_cannot_be_read_is_ended_and_says_why(cam_server: Any, cam_context: Any) -> None:
    cam_context.add_init_script(FAKE_XR + "window.__xr.noSpaces = true;")
    page, _ = open_page(cam_context, cam_server.operator_url())
    page.wait_for_selector("#xr-row:not([hidden])", timeout=15_000)
    page.click("#btn-xr")
    page.wait_for_function("document.getElementById('dev-xr').textContent.startsWith('could not start')")
    assert "no reference space among local-floor, local" in (page.text_content("#dev-xr") or "")
    assert page.evaluate("__xr.session.ended")
    assert page.evaluate("blendagger.xr.session") is None
    assert page.evaluate("blendagger.command.twist") == [0, 0, 0, 0, 0, 0]


@pytest.fixture(scope="module", autouse=True)
def _artifacts_dir() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
