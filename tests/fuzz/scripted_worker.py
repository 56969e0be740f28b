"""A policy worker that only answers ``load``: a real websocket server speaking the worker protocol
(server metadata first, then an ``Ack`` per ``LoadRequest``), so the lab's hot-load endpoint has a
worker to talk to without torch."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

from websockets.asyncio.server import serve

from server.core.protocol import Ack, ErrorCode, ErrorMessage, LoadRequest, ServerMetadata, decode, encode


class LoadOnlyWorker:
    """``with LoadOnlyWorker() as worker:`` serves ``ws://127.0.0.1:{worker.port}``; records loads."""

    def __init__(self, *, refuse: bool = False, detail: str | None = None) -> None:
        self.refuse = refuse  # answer every load with a typed error instead
        self.detail = detail  # the Ack's detail (default: loaded-<n>)
        self.loaded: list[str] = []
        self.port = 0
        self._ready = threading.Event()
        self._stop: asyncio.Future[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    async def _handle(self, ws: Any) -> None:
        await ws.send(encode(ServerMetadata("p", "base", 7, 16, 8, 2, {"x": (3,)})))
        async for frame in ws:
            request = decode(frame)
            if isinstance(request, LoadRequest) and self.refuse:
                await ws.send(
                    encode(ErrorMessage(ErrorCode.BAD_REQUEST, "no checkpoint there", request.request_id))
                )
            elif isinstance(request, LoadRequest):
                self.loaded.append(request.checkpoint_path)
                detail = self.detail or f"loaded-{len(self.loaded)}"
                await ws.send(encode(Ack(request.request_id, detail=detail)))
            else:
                await ws.send(encode(ErrorMessage(ErrorCode.BAD_REQUEST, "this worker only loads", 0)))

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = self._loop.create_future()
        async with serve(self._handle, "127.0.0.1", 0) as server:
            self.port = next(iter(server.sockets)).getsockname()[1]
            self._ready.set()
            await self._stop

    def __enter__(self) -> LoadOnlyWorker:
        self._thread.start()
        if not self._ready.wait(10):
            raise RuntimeError("the load-only worker did not start in 10 s")
        return self

    def __exit__(self, *_: object) -> None:
        assert self._loop is not None and self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set_result, None)
        self._thread.join(10)
