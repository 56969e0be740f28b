"""The REST boundary's validators, shared by every router of ``server.lab.api``.

Whatever reaches SQL, a file name or the episode format is checked here, so a malformed request
gets a 422 naming the field and the rule, never a 500 and never a dead recorder:

- row ids 1..2**53-1 and offsets 0..2**53-1, :data:`IdPath`, :data:`IdQuery`, :data:`RowId`,
  :data:`OffsetQuery`: within SQLite's and PostgreSQL's BIGINT (2**63 overflowed SQLite), exact
  in a JSON number of JavaScript (the staff page) and in the OpenAPI document (2**63-1 would be
  printed as the float 2**63 there);
- seeds 0..2**32-1 (:data:`SEED_MAX`: what numpy's legacy ``RandomState``, robosuite and torch all
  take; an evaluation's ``seed + i`` must fit too): :data:`Seed`;
- episode ids by the episode format's file-name rule (``server.core.episode_validation``):
  :data:`EpisodeId`, :data:`EpisodeIdPath`; operator session ids: :data:`SessionId`;
- text bounded by its column and printable (no NUL: PostgreSQL and HDF5 refuse it): :data:`Name`,
  :data:`Label`, :data:`ModeName`, :data:`StationName`, :data:`Reason`, :data:`CheckpointPathText`;
- extras (metadata, config, metrics), :data:`Extras`: what msgpack and JSON both carry (null, bool,
  int64, finite float, str, list, str-keyed map), at most ``MAX_METADATA_DEPTH`` levels below the
  top map and :data:`EXTRAS_MAX_BYTES` of JSON;
- JSON bodies: strict RFC 8259 (no NaN, no Infinity, no number that overflows to inf) through
  :class:`ValidatedRoute`, whose 422s never echo the input.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Coroutine, Sequence
from typing import Annotated, Any, Final

from fastapi import HTTPException, Path, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from pydantic import AfterValidator, Field

from server.core.episode_validation import (
    EPISODE_ID_MAX_CHARS,
    EPISODE_ID_PATTERN,
    MAX_REASON_CHARS,
    validate_episode_id,
    validate_metadata,
    validate_reason,
)
from server.lab.db import (
    MODE_MAX_CHARS,
    NAME_MAX_CHARS,
    PATH_MAX_CHARS,
    SESSION_ID_MAX_CHARS,
    STATION_MAX_CHARS,
)

MAX_ROW_ID: Final = 2**53 - 1  # JavaScript's Number.MAX_SAFE_INTEGER
SEED_MAX: Final = 2**32 - 1
EXTRAS_MAX_BYTES: Final = 64 * 1024
_INT64_MIN: Final = -(2**63)
_INT64_MAX: Final = 2**63 - 1
_SHOWN_CHARS: Final = 200
_EPISODE_ID_REGEX: Final = f"^{EPISODE_ID_PATTERN.pattern}$"
_SESSION_ID_REGEX: Final = "^[A-Za-z0-9_-]+$"
# Patterns shown in the OpenAPI document; the AfterValidators enforce them with a clearer message
# (the episode format's EpisodeFormatError is a ValueError, which pydantic reports as a 422).
_NO_CONTROL_REGEX: Final = r"^[^\x00-\x1f\x7f]*$"

# ----------------------------------------------------------------------------- integers

_ID_DOC = "a row id, 1..2**53-1"
IdPath = Annotated[int, Path(ge=1, le=MAX_ROW_ID, description=_ID_DOC)]
IdQuery = Annotated[int | None, Query(ge=1, le=MAX_ROW_ID, description=_ID_DOC)]
OffsetQuery = Annotated[int, Query(ge=0, le=MAX_ROW_ID, description="rows to skip, 0..2**53-1")]
RowId = Annotated[int, Field(ge=1, le=MAX_ROW_ID, description=_ID_DOC)]
Seed = Annotated[int, Field(ge=0, le=SEED_MAX, description="a simulator seed, 0..2**32-1")]

# ----------------------------------------------------------------------------- text


def printable(text: str) -> str:
    """Refuse control and other non-printable characters (NUL, newlines, U+2028, ...)."""
    if not text.isprintable():
        raise ValueError("only printable characters are accepted (no NUL, tab, newline or control)")
    return text


def _text(max_chars: int, min_chars: int = 0) -> Any:
    return Field(min_length=min_chars, max_length=max_chars, json_schema_extra={"pattern": _NO_CONTROL_REGEX})


Name = Annotated[str, _text(NAME_MAX_CHARS, 1), AfterValidator(printable)]
Label = Annotated[str, _text(NAME_MAX_CHARS), AfterValidator(printable)]
ModeName = Annotated[str, _text(MODE_MAX_CHARS, 1), AfterValidator(printable)]
StationName = Annotated[str, _text(STATION_MAX_CHARS, 1), AfterValidator(printable)]
Reason = Annotated[str, _text(MAX_REASON_CHARS, 1), AfterValidator(validate_reason)]
CheckpointPathText = Annotated[str, _text(PATH_MAX_CHARS, 1), AfterValidator(printable)]
_EPISODE_ID_DOC = f"1-{EPISODE_ID_MAX_CHARS} of A-Z a-z 0-9 _ . -, not starting with . or -"
_EPISODE_ID_SCHEMA: Final = {"pattern": _EPISODE_ID_REGEX}
EpisodeId = Annotated[
    str,
    Field(
        min_length=1,
        max_length=EPISODE_ID_MAX_CHARS,
        description=_EPISODE_ID_DOC,
        json_schema_extra=_EPISODE_ID_SCHEMA,
    ),
    AfterValidator(validate_episode_id),
]
EpisodeIdPath = Annotated[
    str,
    Path(
        min_length=1,
        max_length=EPISODE_ID_MAX_CHARS,
        description=_EPISODE_ID_DOC,
        json_schema_extra=_EPISODE_ID_SCHEMA,
    ),
    AfterValidator(validate_episode_id),
]
_SESSION_ID_DOC = f"1-{SESSION_ID_MAX_CHARS} of A-Z a-z 0-9 _ -"
SessionId = Annotated[
    str,
    Field(
        min_length=1, max_length=SESSION_ID_MAX_CHARS, pattern=_SESSION_ID_REGEX, description=_SESSION_ID_DOC
    ),
]
SessionIdPath = Annotated[
    str,
    Path(
        min_length=1, max_length=SESSION_ID_MAX_CHARS, pattern=_SESSION_ID_REGEX, description=_SESSION_ID_DOC
    ),
]

# ----------------------------------------------------------------------------- extras


def checked_extras(value: dict[str, Any]) -> dict[str, Any]:
    """Free-form extras that the episode format, the database and JSON all carry unchanged."""
    validate_metadata(value, "value")  # types, finite floats, depth, item count, UTF-8 text
    _ints_fit_int64(value, "value")
    size = len(json.dumps(value, allow_nan=False, separators=(",", ":")))
    if size > EXTRAS_MAX_BYTES:
        raise ValueError(f"value has {size} bytes of JSON; at most {EXTRAS_MAX_BYTES}")
    return value


def _ints_fit_int64(value: object, where: str) -> None:
    # Depth is bounded by validate_metadata before this walk.
    if isinstance(value, dict):
        for key, item in value.items():
            _ints_fit_int64(item, f"{where}.{str(key)[:40]}")
    elif isinstance(value, list | tuple):
        for index, item in enumerate(value):
            _ints_fit_int64(item, f"{where}[{index}]")
    elif isinstance(value, int) and not isinstance(value, bool) and not _INT64_MIN <= value <= _INT64_MAX:
        raise ValueError(f"{where} is an integer of {value.bit_length()} bits, outside int64")


Extras = Annotated[dict[str, Any], AfterValidator(checked_extras)]

# ----------------------------------------------------------------------------- JSON and errors


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON; only finite numbers are accepted")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"the number {text[:40]} overflows a double; only finite numbers are accepted")
    return value


def strict_json_loads(body: bytes) -> Any:
    """``json.loads`` that refuses what RFC 8259 does not allow, as a ``JSONDecodeError`` (422)."""
    try:
        return json.loads(body, parse_constant=_refuse_constant, parse_float=_finite_float)
    except json.JSONDecodeError:
        raise
    except RecursionError:
        raise json.JSONDecodeError("the JSON is nested too deeply to parse", "", 0) from None
    except ValueError as exc:  # NaN / Infinity / 1e400, an integer of > 4300 digits, bad UTF-8
        raise json.JSONDecodeError(str(exc)[:_SHOWN_CHARS], "", 0) from None


class StrictJsonRequest(Request):
    """A request whose JSON body is parsed by :func:`strict_json_loads`."""

    async def json(self) -> Any:
        if not hasattr(self, "_strict_json"):
            self._strict_json = strict_json_loads(await self.body())
        return self._strict_json


def _shown(value: object) -> object:
    if isinstance(value, bool | int) or value is None:
        return value
    return str(value)[:_SHOWN_CHARS]


def validation_errors(errors: Sequence[Any]) -> list[dict[str, Any]]:
    """pydantic's errors without the input (it may be huge, or NaN that JSON cannot carry)."""
    out = []
    for error in errors:
        item: dict[str, Any] = {k: error[k] for k in ("type", "msg") if k in error}
        item["loc"] = [_shown(part) for part in error.get("loc", ())]
        ctx = error.get("ctx")
        if isinstance(ctx, dict):
            item["ctx"] = {str(k): _shown(v) for k, v in ctx.items()}
        out.append(item)
    return out


def unprocessable(loc: Sequence[str | int], msg: str) -> HTTPException:
    """A 422 shaped like the validation errors (``{"detail": [{"type", "loc", "msg"}]}``)."""
    return HTTPException(422, [{"type": "value_error", "loc": list(loc), "msg": msg}])


class ValidatedRoute(APIRoute):
    """Strict JSON bodies, and 422s listing type, loc, msg and ctx, never the input."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def validated(request: Request) -> Response:
            try:
                return await handler(StrictJsonRequest(request.scope, request.receive))
            except RequestValidationError as exc:
                raise HTTPException(422, validation_errors(exc.errors())) from exc

        return validated
