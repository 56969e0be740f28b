"""The page's device glue in Chromium: a gamepad (Gamepad API) and a SpaceMouse (WebHID).

Headless Chromium has neither device, so each test installs a stand-in before the page loads:
``navigator.getGamepads`` returning one standard-mapping pad, and ``navigator.hid`` with one
3Dconnexion device that was granted earlier and that delivers recorded input reports (the
bytes of ``tests/js/fixtures/spacemouse_reports.json``). The page's own code does the rest.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.timeout(60)

REPORTS = json.loads(
    (Path(__file__).resolve().parents[1] / "js" / "fixtures" / "spacemouse_reports.json").read_text()
)

FAKE_GAMEPAD = """
(() => {
  const buttons = Array.from({ length: 17 }, () => ({ value: 0, pressed: false, touched: false }));
  buttons[0] = { value: 1, pressed: true, touched: true };  // A: close the gripper
  const pad = { id: "Test pad (STANDARD GAMEPAD)", index: 0, connected: true, mapping: "standard",
                axes: [0.5, -1.0, 0.0, 0.0], buttons, timestamp: 1 };
  navigator.getGamepads = () => [pad, null, null, null];
})();
"""

FAKE_HID = """
(() => {
  const listeners = [];
  const device = {
    vendorId: 0x256f, productId: 0xc635, productName: "SpaceMouse Compact (test)", opened: false,
    async open() { this.opened = true; },
    addEventListener(type, fn) { if (type === "inputreport") listeners.push(fn); },
  };
  window.__hidReport = (reportId, hex) => {
    const bytes = new Uint8Array(hex.match(/../g).map((h) => parseInt(h, 16)));
    const event = { reportId, device, data: new DataView(bytes.buffer) };
    listeners.forEach((fn) => fn(event));
  };
  Object.defineProperty(navigator, "hid", { value: {
    async getDevices() { return [device]; },
    async requestDevice() { return [device]; },
    addEventListener() {},
  } });
})();
"""


def _command(page: Any) -> dict[str, Any]:
    value: dict[str, Any] = page.evaluate("({...blendagger.command})")
    return value


def test_a_standard_gamepad_drives_the_command(live: Any, context: Any) -> None:
    context.add_init_script(FAKE_GAMEPAD)
    page = context.new_page()
    page.goto(live.operator_url())
    page.wait_for_function("blendagger.command.twist[0] !== 0", timeout=10_000)
    cmd = _command(page)
    # Stick up (-1) = away from you = -x; right (0.5) = +y, after the default deadzone of 0.08.
    assert cmd["twist"][0] == pytest.approx(-1.0)
    assert cmd["twist"][1] == pytest.approx((0.5 - 0.08) / (1 - 0.08))
    assert cmd["twist"][2:] == [0, 0, 0, 0]
    assert (cmd["gripper"], cmd["gripperActive"]) == (1, True)
    assert "Test pad" in (page.text_content("#dev-gamepad") or "")


def test_a_spacemouse_over_webhid_drives_the_command(live: Any, context: Any) -> None:
    context.add_init_script(FAKE_HID)
    page = context.new_page()
    page.goto(live.operator_url())
    page.wait_for_function(
        "document.getElementById('dev-spacemouse').textContent.includes('test')", timeout=10_000
    )
    translation = next(r for r in REPORTS if r["name"] == "translation")  # raw (350, -175, 0)
    page.evaluate("([id, hex]) => __hidReport(id, hex)", [translation["report_id"], translation["hex"]])
    page.wait_for_function("blendagger.command.twist[1] !== 0", timeout=5_000)
    cmd = _command(page)
    # HID +X (right) -> robot +y; HID Y = -0.5 (pushed away) -> robot x = -0.5 (away from you).
    assert cmd["twist"][1] == pytest.approx(1.0)
    assert cmd["twist"][0] == pytest.approx(-(0.5 - 0.08) / (1 - 0.08))
    buttons = next(r for r in REPORTS if r["name"] == "buttons_left")
    page.evaluate("([id, hex]) => __hidReport(id, hex)", [buttons["report_id"], buttons["hex"]])
    page.wait_for_function("blendagger.command.gripperActive", timeout=5_000)
    assert _command(page)["gripper"] == 1
    # Focus lost: the page forgets the device's last reading and commands zero.
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    assert _command(page)["twist"] == [0, 0, 0, 0, 0, 0]
