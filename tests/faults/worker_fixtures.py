"""For the worker fault tests: tiny real checkpoints (20 training steps on the synthetic reaching
task) and a flooding client in its own process."""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import shutil
from pathlib import Path
from typing import Any

import numpy as np
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus

from server.core import protocol as p
from tests.policy_worker.synthetic import write_demos


def tiny_checkpoint(root: Path, seed: int = 1) -> Path:
    """A briefly trained ``cpu-small`` checkpoint at ``root/ckpt`` (a few seconds on one CPU)."""
    from policy_worker.training import base_config, train_policy

    demos = write_demos(root / "demos", 20)
    config = base_config(
        "cpu-small", (demos,), root / "ckpt", num_steps=20, seed=seed, progress=False, torch_threads=1
    )
    return train_policy(config)


def copy_with_id(checkpoint: Path, target: Path, checkpoint_id: str) -> Path:
    """A copy of ``checkpoint`` at ``target`` that reports ``checkpoint_id`` (same weights)."""
    shutil.copytree(checkpoint, target)
    config_path = target / "config.json"
    config = json.loads(config_path.read_text(encoding="utf-8"))
    config["checkpoint_id"] = checkpoint_id
    config_path.write_text(json.dumps(config), encoding="utf-8")
    return target


class Flood:
    """A separate process flooding the worker with ``infer`` over ``n_connections`` connections.

    Each admitted connection keeps ``window`` requests outstanding (a new one per reply), so the
    counted replies are exactly those the worker answered it. Counts are shared with the parent.
    """

    def __init__(self, url: str, api_key: str, n_connections: int, window: int = 4) -> None:
        context = multiprocessing.get_context("spawn")
        self.replies = context.Value("q", 0)
        self.admitted = context.Value("q", 0)
        self.refused = context.Value("q", 0)
        self.other_status = context.Value("q", 0)  # refusals that were not HTTP 503
        self._stop = context.Event()
        self._process = context.Process(
            target=_flood_main,
            args=(url, api_key, n_connections, window, self.replies, self.admitted, self.refused),
            kwargs={"other_status": self.other_status, "stop": self._stop},
            daemon=True,
        )

    def __enter__(self) -> Flood:
        self._process.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()
        self._process.join(timeout=30)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=10)


def _flood_main(
    url: str,
    api_key: str,
    n: int,
    window: int,
    replies: Any,
    admitted: Any,
    refused: Any,
    *,
    other_status: Any,
    stop: Any,
) -> None:
    asyncio.run(_flood(url, api_key, n, window, replies, admitted, refused, other_status, stop))


async def _flood(
    url: str,
    api_key: str,
    n: int,
    window: int,
    replies: Any,
    admitted: Any,
    refused: Any,
    other_status: Any,
    stop: Any,
) -> None:
    frame = p.encode(
        p.InferRequest(7, {"robot0_eef_pos": np.zeros((2, 3)), "object-state": np.zeros((2, 3))})
    )

    async def one() -> None:
        try:
            ws = await connect(url, additional_headers={"X-API-Key": api_key}, open_timeout=30)
        except InvalidStatus as exc:
            counter = refused if exc.response.status_code == 503 else other_status
            with counter.get_lock():
                counter.value += 1
            return
        with admitted.get_lock():
            admitted.value += 1
        async with ws:
            await ws.recv()  # metadata
            for _ in range(window):
                await ws.send(frame)
            while not stop.is_set():
                try:
                    reply = await asyncio.wait_for(ws.recv(), timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(p.decode(reply), p.InferReply):  # type: ignore[arg-type]
                    with replies.get_lock():
                        replies.value += 1
                await ws.send(frame)

    await asyncio.gather(*(one() for _ in range(n)), return_exceptions=True)
