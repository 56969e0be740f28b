"""How clients prove they may use the policy worker: shared by the worker, its clients and ``up``.

The key travels in the websocket's opening handshake, as ``Authorization: Bearer <key>``,
``Authorization: Api-Key <key>`` (openpi-client's convention) or ``X-API-Key: <key>``.
``blendagger up`` keeps a generated key 0600 in ``<var_dir>/worker_api_key`` and hands it to the
worker and to the server's clients in ``$BLENDAGGER_WORKER_API_KEY``, never on a command line,
where ``ps`` shows it.
"""

from __future__ import annotations

import hmac
import ipaddress
from typing import Final

WORKER_API_KEY_ENV: Final = "BLENDAGGER_WORKER_API_KEY"
WORKER_API_KEY_FILE: Final = "worker_api_key"  # under the var dir, mode 0600
AUTH_SCHEMES: Final = ("bearer", "api-key")  # ``Authorization: <scheme> <key>``, case-insensitive
LOOPBACK_NAMES: Final = ("localhost",)


def auth_headers(api_key: str | None) -> dict[str, str]:
    """The handshake headers a client sends (none without a key)."""
    return {"Authorization": f"Api-Key {api_key}"} if api_key else {}


def key_from_headers(authorization: list[str], x_api_key: list[str]) -> str | None:
    """The key a handshake carries, from all values of both headers; ``None`` if none or ambiguous."""
    keys: list[str] = []
    for value in authorization:
        scheme, _, token = value.strip().partition(" ")
        if scheme.lower() in AUTH_SCHEMES and token.strip():
            keys.append(token.strip())
    keys += [value.strip() for value in x_api_key if value.strip()]
    if len(set(keys)) != 1:
        return None  # no key, or two different keys: refuse rather than guess
    return keys[0]


def key_matches(given: str | None, expected: str) -> bool:
    """Constant-time comparison (``hmac.compare_digest``)."""
    if given is None:
        return False
    return hmac.compare_digest(given.encode(), expected.encode())


def is_loopback_host(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1); False for ``0.0.0.0`` or ``""``."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False
