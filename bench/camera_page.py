"""The operator page's camera views: frames per second shown, capture-to-display age, encoding cost.

Starts the real server of ``examples/stations/xarm_fake.toml`` (xArm adapter on its SDK fake, two
fake cameras at 30 fps; ``tests/browser/camera_harness.py``) and opens the operator page in
Debian's headless Chromium, which shows both cameras over ``/ws/cameras``. For each camera size
(the file's 128x128 and 640x480) it measures over ``--seconds``:

* shown: frames per second that reached each tile (decoded and on screen; the stream's cap is
  ``CameraStreamConfig.max_fps``, 15 by default);
* capture -> display: the frame's age when the server sent it (capture time on the camera
  thread's monotonic clock) plus the page's receive-to-shown time (JPEG decode), p50/p99;
* encode: JPEG encoding time per frame on the encoder thread, and that thread's share of a core;
* loop overruns of the 30 Hz control loop meanwhile.

Run: ``.venv/bin/python bench/camera_page.py [--seconds 10]``. Needs chromium (apt-get install
chromium); prints figures, asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.browser.camera_harness import camera_server
from tests.browser.harness import chromium

# Wrap the page's camera panel to record, per shown frame, its age on screen (ms).
_RECORD = """
(() => {
  const panel = blendagger.cameras;
  const show = panel.show.bind(panel);
  window.__shown = [];
  panel.show = async (tile, header) => {
    const received = performance.now();
    await show(tile, header);
    window.__shown.push([tile.root.dataset.camera, header.ageMs + performance.now() - received]);
  };
})();
"""


def _p(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def measure(size: tuple[int, int], seconds: float) -> None:
    with (
        tempfile.TemporaryDirectory() as tmp,
        camera_server(Path(tmp), camera_size_px=size) as server,
        chromium() as browser,
    ):
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(server.operator_url())
        page.wait_for_function("blendagger.cameras && blendagger.cameras.state.names.length === 2")
        page.wait_for_selector('.camera-tile[data-kind="live"]', timeout=15_000)
        page.wait_for_timeout(1000)  # warm up
        page.evaluate(_RECORD)
        encoder = server.app.state.camera_stream
        encoded0, encode_s0 = encoder.frames_encoded, encoder.encode_s_total
        overruns0 = server.station.loop.n_overruns
        started = time.monotonic()
        page.wait_for_timeout(int(seconds * 1000))
        elapsed_s = time.monotonic() - started
        shown = page.evaluate("window.__shown")
        encoded = encoder.frames_encoded - encoded0
        encode_s = encoder.encode_s_total - encode_s0
        overruns = server.station.loop.n_overruns - overruns0
    print(f"{size[0]}x{size[1]}, two cameras, {elapsed_s:.1f} s:")
    for camera in ("external", "wrist"):
        ages = [age for name, age in shown if name == camera]
        print(
            f"  {camera:9s} shown {len(ages) / elapsed_s:5.1f} fps   capture->display "
            f"p50 {_p(ages, 50):6.1f} ms  p99 {_p(ages, 99):6.1f} ms"
        )
    per_frame_ms = 1000 * encode_s / max(1, encoded)
    print(
        f"  encode {per_frame_ms:.2f} ms/frame, {encoded / elapsed_s:.1f} frames/s, "
        f"{100 * encode_s / elapsed_s:.1f} % of a core; control-loop overruns: {overruns}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    for size in ((128, 128), (640, 480)):
        measure(size, args.seconds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
