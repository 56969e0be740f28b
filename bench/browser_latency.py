"""End-to-end latency from a browser input event to the adapter command, over loopback.

Starts the real server (``server.lab.app``) with the MuJoCo adapter and a still policy, opens the
operator page in Debian's headless Chromium, claims control, starts an episode, then presses
and releases a key ``--trials`` times. For each press it measures, on the machine's wall
clock (browser and server share it):

* ``event -> command``: the browser's ``keydown`` event timestamp (``performance.timeOrigin +
  event.timeStamp``) to the first adapter command whose y component follows the key (the
  control loop's ``adapter.command`` call). Includes the page's input period (60 Hz), the
  websocket, the latest-wins mailbox and the wait for the next 30 Hz control tick.
* ``send -> command``: the browser's send of the first OperatorInput carrying the key
  (``client_time_ms``, recorded by the page's link) to that same command.

Prints p50/p99/max of both. Run: ``MUJOCO_GL=egl .venv/bin/python bench/browser_latency.py``.
The 3D view is off (headless software WebGL would only add CPU load). Needs chromium and
robosuite; takes about a minute.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.browser.harness import chromium, live_server

# The page records when each input frame with a nonzero y left it (epoch ms).
_RECORD_SENDS = """
(() => {
  const link = blendagger.link;
  const send = link.sendInput.bind(link);
  window.__sendsWithY = [];
  link.sendInput = (cmd) => {
    const before = performance.timeOrigin + performance.now();
    const sent = send(cmd);
    if (sent && cmd.twist[1] !== 0) window.__sendsWithY.push(before);
    return sent;
  };
})();
"""


def _percentiles(values_ms: list[float]) -> str:
    a = np.asarray(values_ms)
    return (
        f"p50 {np.percentile(a, 50):6.1f} ms   p99 {np.percentile(a, 99):6.1f} ms   "
        f"max {a.max():6.1f} ms   (n = {a.size})"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--task", default="lift")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    event_to_command: list[float] = []
    send_to_command: list[float] = []
    with (
        tempfile.TemporaryDirectory() as tmp,
        live_server(Path(tmp), task=args.task, scene_view=False) as live,
        chromium() as browser,
    ):
        page = browser.new_page()
        page.goto(live.operator_url())
        page.wait_for_selector('#conn-status[data-state="open"]', timeout=20_000)
        page.click("#btn-claim")
        page.wait_for_selector('body[data-you-control="true"]', state="attached", timeout=20_000)
        page.click("#btn-start")
        page.wait_for_selector('body[data-episode="running"]', state="attached", timeout=60_000)
        deadline = time.monotonic() + 20.0
        while live.station.snapshot().holding and time.monotonic() < deadline:
            page.wait_for_timeout(50)
        page.evaluate(_RECORD_SENDS)
        sign = 1
        for _ in range(args.trials):
            code = "KeyD" if sign > 0 else "KeyA"
            page.evaluate("window.__sendsWithY = []")
            page.keyboard.down(code)
            page.wait_for_timeout(150)
            page.keyboard.up(code)
            page.wait_for_timeout(250)  # alpha back to 1, the next press starts from rest
            event_ms = float(page.evaluate("blendagger.keyboardEventMs"))
            sends = page.evaluate("window.__sendsWithY")
            commands = live.adapter.commands_since(event_ms)
            first = next((t for t, action in commands if sign * action[1] > 1e-6), None)
            if first is None or not sends:
                print(f"trial without a matching command ({code}); skipped", file=sys.stderr)
                continue
            event_to_command.append(first - event_ms)
            send_to_command.append(first - float(sends[0]))
            sign = -sign
        page.click("#btn-stop")

    if not event_to_command:
        print("no trial produced a command", file=sys.stderr)
        return 1
    print("browser input -> adapter command, loopback, 30 Hz control loop, page input at 60 Hz")
    print(f"  keydown event -> adapter.command : {_percentiles(event_to_command)}")
    print(f"  websocket send -> adapter.command: {_percentiles(send_to_command)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
