"""The wire protocol's exception tree: everything a peer can get wrong is one of these.

``code`` is the ``ErrorCode`` value an ``ErrorMessage`` carries back to the peer
(``server.core.protocol.error_from_exception``). :func:`quote` shortens what the peer sent
before an error message quotes it, so an error never echoes a large frame back.
"""

from __future__ import annotations

from typing import ClassVar, Final

_QUOTE_CHARS: Final = 60


class ProtocolError(ValueError):
    """Base of every error raised while encoding or decoding a frame."""

    code: ClassVar[str] = "protocol_error"


class FrameTooLarge(ProtocolError):
    code = "frame_too_large"


class MalformedFrame(ProtocolError):
    code = "malformed_frame"


class UnknownMessageType(ProtocolError):
    code = "unknown_message_type"


class VersionMismatch(ProtocolError):
    code = "version_mismatch"


class InvalidField(ProtocolError):
    code = "invalid_field"


def quote(value: object) -> str:
    """``repr(value)``, cut to about 60 characters."""
    try:
        text = repr(value)
    except Exception:  # a value whose repr fails (an int over Python's digit limit) is named by type
        text = f"<{type(value).__name__}>"
    return text if len(text) <= _QUOTE_CHARS else text[: _QUOTE_CHARS - 3] + "..."
