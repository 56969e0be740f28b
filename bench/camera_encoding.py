"""Frame encodings for the episode file: bytes and CPU per tick, and PSNR, by measurement.

Usage: MUJOCO_GL=egl .venv/bin/python bench/camera_encoding.py [--ticks 90] [--sizes 128x128 640x480]
    [--source mujoco|fake] [--repeats 3]

Frames: robosuite Lift driven by its scripted expert (reach, grasp, lift), rendered each
control tick by the MuJoCo camera backend from two cameras (``agentview`` and
``robot0_eye_in_hand``), or the fake camera's synthetic frames (``--source fake``). A tick is
one frame of each camera (two frames). Encodings: raw uint8; PNG (``cv2.imencode``, levels 1
and 6); JPEG (quality 90 and 75); H.264 in 1 s chunks (PyAV/libx264, yuv420p, one thread, a
fresh encoder per chunk, so each chunk decodes on its own). CPU is ``time.process_time()``
(all threads), the minimum over ``--repeats`` passes, RGB<->BGR conversion included. PSNR is
per frame over all channels (dB, higher is closer; lossless prints "lossless").
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import av
import cv2
import numpy as np

from robot_adapters.cameras import (
    ROBOSUITE_VISIBLE_GEOM_GROUPS,
    FakeCameraConfig,
    FakeFrameSource,
    LockedMjState,
    MujocoCameraConfig,
    MujocoFrameSource,
)
from robot_adapters.expert_registry import make_expert
from robot_adapters.mujoco_sim import MujocoAdapter, MujocoConfig

CAMERAS = ("agentview", "robot0_eye_in_hand")
CHUNK_S = 1.0
RATE_HZ = 30.0
Stream = list[Any]  # frames of one camera, each (H, W, 3) uint8 RGB


@dataclass(frozen=True)
class Result:
    name: str
    bytes_per_tick: float
    encode_ms_per_tick: float
    decode_ms_per_tick: float
    psnr_mean_db: float  # inf: lossless
    psnr_min_db: float


def rendered_streams(ticks: int, width: int, height: int) -> tuple[list[Stream], float]:
    """Two cameras' frames over ``ticks`` expert-driven Lift ticks, and render ms per frame."""
    streams: list[Stream] = [[] for _ in CAMERAS]
    render_s = 0.0
    with MujocoAdapter(MujocoConfig(task="lift")) as adapter:
        adapter.reset(3)
        expert = make_expert(adapter)
        state = LockedMjState.of_adapter(adapter)
        sources = [
            MujocoFrameSource(
                MujocoCameraConfig(
                    camera=name,
                    width_px=width,
                    height_px=height,
                    fps=1000.0,
                    visible_geom_groups=ROBOSUITE_VISIBLE_GEOM_GROUPS,
                ),
                state,
            )
            for name in CAMERAS
        ]
        for source in sources:
            source.open()
        try:
            for _ in range(ticks):
                adapter.command(expert.act())
                for stream, source in zip(streams, sources, strict=True):
                    started = time.perf_counter()
                    raw = source.read()
                    render_s += time.perf_counter() - started
                    assert raw is not None
                    stream.append(raw.image)
        finally:
            for source in sources:
                source.close()
    return streams, render_s / (ticks * len(CAMERAS)) * 1e3


def fake_streams(ticks: int, width: int, height: int) -> list[Stream]:
    streams: list[Stream] = []
    for name in CAMERAS:
        source = FakeFrameSource(FakeCameraConfig(name=name, width_px=width, height_px=height))
        source.open()
        streams.append([source.image(n, n / RATE_HZ) for n in range(ticks)])
    return streams


def psnr_db(a: Any, b: Any) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def timed_min(repeats: int, work: Callable[[], Any]) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeats):
        started = time.process_time()
        out = work()
        best = min(best, time.process_time() - started)
    return best, out


def per_frame_codec(
    name: str,
    streams: list[Stream],
    encode: Callable[[Any], bytes],
    decode: Callable[[bytes, Any], Any],
    repeats: int,
) -> Result:
    ticks = len(streams[0])
    encode_s, blobs = timed_min(repeats, lambda: [[encode(f) for f in s] for s in streams])
    shapes = [s[0].shape for s in streams]
    decode_s, decoded = timed_min(
        repeats, lambda: [[decode(b, shape) for b in bs] for bs, shape in zip(blobs, shapes, strict=True)]
    )
    psnrs = [psnr_db(a, b) for s, d in zip(streams, decoded, strict=True) for a, b in zip(s, d, strict=True)]
    return Result(
        name=name,
        bytes_per_tick=sum(len(b) for bs in blobs for b in bs) / ticks,
        encode_ms_per_tick=encode_s / ticks * 1e3,
        decode_ms_per_tick=decode_s / ticks * 1e3,
        psnr_mean_db=float(np.mean(psnrs)),
        psnr_min_db=float(np.min(psnrs)),
    )


def image_codecs(streams: list[Stream], repeats: int) -> list[Result]:
    def raw_encode(frame: Any) -> bytes:
        return np.ascontiguousarray(frame).tobytes()

    def raw_decode(blob: bytes, shape: Any) -> Any:
        return np.frombuffer(blob, dtype=np.uint8).reshape(shape).copy()

    def cv2_encode(ext: str, params: list[int]) -> Callable[[Any], bytes]:
        def encode(frame: Any) -> bytes:
            ok, buffer = cv2.imencode(ext, cv2.cvtColor(frame, cv2.COLOR_RGB2BGR), params)
            assert ok
            return buffer.tobytes()

        return encode

    def cv2_decode(blob: bytes, shape: Any) -> Any:
        bgr = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    return [
        per_frame_codec("raw uint8", streams, raw_encode, raw_decode, repeats),
        per_frame_codec(
            "PNG level 1", streams, cv2_encode(".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]), cv2_decode, repeats
        ),
        per_frame_codec(
            "PNG level 6", streams, cv2_encode(".png", [cv2.IMWRITE_PNG_COMPRESSION, 6]), cv2_decode, repeats
        ),
        per_frame_codec(
            "JPEG q90", streams, cv2_encode(".jpg", [cv2.IMWRITE_JPEG_QUALITY, 90]), cv2_decode, repeats
        ),
        per_frame_codec(
            "JPEG q75", streams, cv2_encode(".jpg", [cv2.IMWRITE_JPEG_QUALITY, 75]), cv2_decode, repeats
        ),
    ]


def h264_chunks(streams: list[Stream], repeats: int, crf: int, preset: str) -> Result:
    """H.264 in chunks of ``CHUNK_S``: each chunk a fresh encoder (starts with a keyframe)."""
    chunk = round(CHUNK_S * RATE_HZ)
    height, width = streams[0][0].shape[:2]

    def encode_stream(frames: Stream) -> list[list[bytes]]:
        chunks = []
        for start in range(0, len(frames), chunk):
            codec = av.CodecContext.create("libx264", "w")
            codec.width, codec.height, codec.pix_fmt = width, height, "yuv420p"
            codec.time_base = Fraction(1, round(RATE_HZ))
            codec.framerate = Fraction(round(RATE_HZ), 1)
            codec.thread_count = 1
            codec.options = {"crf": str(crf), "preset": preset, "tune": "zerolatency"}
            packets: list[bytes] = []
            for i, image in enumerate(frames[start : start + chunk]):
                video_frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                video_frame.pts = i
                packets.extend(bytes(p) for p in codec.encode(video_frame))
            packets.extend(bytes(p) for p in codec.encode(None))
            chunks.append(packets)
        return chunks

    def decode_stream(chunks: list[list[bytes]]) -> Stream:
        out: Stream = []
        for packets in chunks:
            codec = av.CodecContext.create("h264", "r")
            for blob in [*packets, None]:
                for decoded in codec.decode(av.Packet(blob) if blob is not None else None):
                    out.append(decoded.to_ndarray(format="rgb24"))
        return out

    ticks = len(streams[0])
    encode_s, encoded = timed_min(repeats, lambda: [encode_stream(s) for s in streams])
    decode_s, decoded = timed_min(repeats, lambda: [decode_stream(c) for c in encoded])
    psnrs = [psnr_db(a, b) for s, d in zip(streams, decoded, strict=True) for a, b in zip(s, d, strict=True)]
    assert all(len(s) == len(d) for s, d in zip(streams, decoded, strict=True)), "decoder lost frames"
    total = sum(len(p) for chunks in encoded for packets in chunks for p in packets)
    return Result(
        name=f"H.264 1 s chunks crf {crf} {preset}",
        bytes_per_tick=total / ticks,
        encode_ms_per_tick=encode_s / ticks * 1e3,
        decode_ms_per_tick=decode_s / ticks * 1e3,
        psnr_mean_db=float(np.mean(psnrs)),
        psnr_min_db=float(np.min(psnrs)),
    )


def print_table(title: str, results: list[Result]) -> None:
    print(f"\n### {title}\n")
    print(
        "| encoding | bytes/tick | MB/s at 30 Hz | encode ms/tick | decode ms/tick | PSNR mean / min (dB) |"
    )
    print("|---|---:|---:|---:|---:|---|")
    for r in results:
        psnr = "lossless" if np.isinf(r.psnr_min_db) else f"{r.psnr_mean_db:.1f} / {r.psnr_min_db:.1f}"
        print(
            f"| {r.name} | {r.bytes_per_tick:,.0f} | {r.bytes_per_tick * RATE_HZ / 1e6:.2f} | "
            f"{r.encode_ms_per_tick:.2f} | {r.decode_ms_per_tick:.2f} | {psnr} |",
            flush=True,
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--ticks", type=int, default=90, help="ticks per size (30 = one 1 s chunk)")
    parser.add_argument("--sizes", nargs="*", default=["128x128", "640x480"], help="WIDTHxHEIGHT")
    parser.add_argument("--source", choices=["mujoco", "fake"], default="mujoco")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    for size in args.sizes:
        width, height = (int(v) for v in size.split("x"))
        if args.source == "mujoco":
            streams, render_ms = rendered_streams(args.ticks, width, height)
            where = f"rendered robosuite Lift, {render_ms:.0f} ms per frame to render"
        else:
            streams, where = fake_streams(args.ticks, width, height), "fake camera frames"
        results = image_codecs(streams, args.repeats)
        results += [h264_chunks(streams, args.repeats, crf, "veryfast") for crf in (18, 23)]
        print_table(f"two {width}x{height} cameras, {args.ticks} ticks ({where})", results)


if __name__ == "__main__":
    main()
