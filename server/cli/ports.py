"""Check, before anything starts, that the ports a command will listen on are distinct and free.

``up`` records demos and trains the default policy on its first run (minutes) before its worker
and server bind their ports; a port taken by another process, or the same port given to the
server and the worker, used to surface only then, as the server's bind error after the worker
had already taken it. Port 0 (the system picks a free one) is never checked.
"""

from __future__ import annotations

import errno
import socket
from collections.abc import Collection, Mapping


def ports_problem(host: str, ports: Mapping[str, int], movable: Collection[str] = ()) -> str | None:
    """One line naming the clash or the taken port, or None when every named port can be bound.

    ``ports`` maps a listener's name (``port``, ``worker_port`` ...) to its TCP port on ``host``.
    A ``movable`` listener must not share a port with another but is not probed: it moves to
    the next free port itself (viser's 3D view does, and the station runs without it anyway).
    """
    by_port: dict[int, str] = {}
    for name, port in ports.items():
        if port == 0:
            continue
        if port in by_port:
            flags = f"--{by_port[port].replace('_', '-')} and --{name.replace('_', '-')}"
            return f"{by_port[port]} and {name} are both {port}: give {flags} different ports"
        by_port[port] = name
    for port, name in by_port.items():
        if name in movable:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            # As the servers bind (uvicorn, websockets): a port in TIME_WAIT is free for them.
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((host, port))
            except OSError as exc:
                where, flag = f"{name} {port} on {host}", f"--{name.replace('_', '-')}"
                if exc.errno == errno.EADDRINUSE:
                    return (
                        f"{where} is already in use by another process (find it with "
                        f"`ss -ltnp 'sport = :{port}'` or `lsof -iTCP:{port} -sTCP:LISTEN`): "
                        f"stop it, or give another port with {flag}"
                    )
                return f"{where} cannot be bound ({exc.strerror or exc}): give another port with {flag}"
    return None
