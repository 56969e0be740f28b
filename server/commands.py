"""Server subcommands. ``up`` is a placeholder until the teleoperation server lands."""

from __future__ import annotations

import argparse
from typing import Any


def register(sub: Any) -> None:
    up = sub.add_parser("up", help="start the worker, the server and the simulation (placeholder)")
    up.add_argument("--host", default="127.0.0.1")
    up.add_argument("--port", type=int, default=8080)
    up.set_defaults(handler=_up)


def _up(args: argparse.Namespace) -> int:
    import functools
    import http.server
    import importlib.resources

    static = importlib.resources.files("web_client") / "static"
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(static))
    with http.server.ThreadingHTTPServer((args.host, args.port), handler) as httpd:
        print(f"blendagger (placeholder service) serving the web client on http://{args.host}:{args.port}/")
        httpd.serve_forever()
    return 0
