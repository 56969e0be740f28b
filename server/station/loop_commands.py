"""Commands other threads post to the control loop, run on the loop thread at the top of a tick.

A command is a callable of the loop; its result (or exception) completes the poster's future.
A command that raises does not stop the loop; a cancelled future's command is skipped.
"""

from __future__ import annotations

import queue
from collections.abc import Callable
from concurrent.futures import Future
from typing import Generic, TypeVar

T = TypeVar("T")


class CommandQueue(Generic[T]):
    """Commands for a ``T`` (the loop), posted from any thread, run by the thread that owns it."""

    def __init__(self) -> None:
        self._commands: queue.SimpleQueue[tuple[Callable[[T], object], Future[object]]] = queue.SimpleQueue()

    def post(self, command: Callable[[T], object]) -> Future[object]:
        """Queue ``command``; the future holds its result or exception."""
        future: Future[object] = Future()
        self._commands.put((command, future))
        return future

    def run(self, target: T) -> None:
        """Run every queued command on ``target`` (owner's thread only)."""
        while True:
            try:
                command, future = self._commands.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                future.set_result(command(target))
            except Exception as exc:  # the caller gets it; the loop goes on
                future.set_exception(exc)
