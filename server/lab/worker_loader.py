"""Hot-loads a checkpoint into the running policy worker: the lab context (after a fine-tune) and
the round jobs both use it, so it lives in neither."""

from __future__ import annotations

from server.core.protocol import Ack, ErrorMessage, LoadRequest, ServerMetadata, decode, encode
from server.lab.db import LabError


class WorkerCheckpointLoader:
    """Sends ``LoadRequest`` to the policy worker over its websocket and waits for the ``Ack``."""

    def __init__(self, url: str, *, api_key: str = "", timeout_s: float = 30.0) -> None:
        self.url = url
        self.api_key = api_key
        self.timeout_s = timeout_s

    def load(self, checkpoint_path: str) -> str:
        from websockets.sync.client import connect

        headers = {"Authorization": f"Bearer {self.api_key}"} if self.api_key else None
        with connect(self.url, additional_headers=headers, open_timeout=self.timeout_s, max_size=None) as ws:
            first = decode(_as_bytes(ws.recv(timeout=self.timeout_s)))
            if isinstance(first, ErrorMessage):
                raise LabError(f"worker refused the connection: {first.code.value}: {first.message}")
            if not isinstance(first, ServerMetadata):
                raise LabError(f"worker sent {first.TYPE!r} first, expected server metadata")
            ws.send(encode(LoadRequest(request_id=1, checkpoint_path=checkpoint_path)))
            while True:
                reply = decode(_as_bytes(ws.recv(timeout=self.timeout_s)))
                if isinstance(reply, Ack) and reply.request_id == 1:
                    return reply.detail
                if isinstance(reply, ErrorMessage):
                    raise LabError(f"worker refused the checkpoint: {reply.code.value}: {reply.message}")


def _as_bytes(frame: str | bytes) -> bytes:
    if isinstance(frame, str):
        raise LabError("worker sent a text frame; the protocol is binary msgpack")
    return frame
