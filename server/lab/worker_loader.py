"""Hot-loads a checkpoint into the running policy worker: the lab context (after a fine-tune) and
the round jobs both use it, so it lives in neither.

The worker requires its API key (``server.core.worker_auth``); without one given here the loader
takes ``$BLENDAGGER_WORKER_API_KEY``, which ``blendagger up`` sets for the server and its jobs.
A relative checkpoint path is made absolute against this process's working directory (where the
lab wrote it) before it is sent: the worker resolves relative paths under its checkpoint roots.
"""

from __future__ import annotations

import os
from pathlib import Path

from websockets.exceptions import InvalidHandshake, InvalidStatus
from websockets.sync.client import connect

from server.core.protocol import Ack, ErrorMessage, LoadRequest, ServerMetadata, decode, encode
from server.core.worker_auth import WORKER_API_KEY_ENV, auth_headers
from server.lab.db import LabError


class WorkerCheckpointLoader:
    """Sends ``LoadRequest`` to the policy worker over its websocket and waits for the ``Ack``."""

    def __init__(self, url: str, *, api_key: str = "", timeout_s: float = 30.0) -> None:
        self.url = url
        self.api_key = api_key or os.environ.get(WORKER_API_KEY_ENV, "")
        self.timeout_s = timeout_s

    def load(self, checkpoint_path: str) -> str:
        path = str(Path(checkpoint_path).absolute())
        try:
            ws = connect(
                self.url,
                additional_headers=auth_headers(self.api_key) or None,
                open_timeout=self.timeout_s,
                max_size=None,
            )
        except InvalidStatus as exc:
            raise LabError(
                f"the policy worker at {self.url} refused the connection: HTTP "
                f"{exc.response.status_code} (is $BLENDAGGER_WORKER_API_KEY the worker's key?)"
            ) from exc
        except (OSError, InvalidHandshake, TimeoutError) as exc:
            raise LabError(f"cannot reach the policy worker at {self.url}: {exc}") from exc
        with ws:
            first = decode(_as_bytes(ws.recv(timeout=self.timeout_s)))
            if isinstance(first, ErrorMessage):
                raise LabError(f"worker refused the connection: {first.code.value}: {first.message}")
            if not isinstance(first, ServerMetadata):
                raise LabError(f"worker sent {first.TYPE!r} first, expected server metadata")
            ws.send(encode(LoadRequest(request_id=1, checkpoint_path=path)))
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
