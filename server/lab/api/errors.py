"""The app's exception handlers: validation errors without the input, database refusals as 4xx.

:func:`install_error_handlers` registers them on an app (``server.lab.app.create_app`` and
``server.lab.api.include_lab_routers`` call it). Routes of :class:`~server.lab.api.validation.ValidatedRoute`
already answer validation errors themselves; the handler here covers every other route. Database
errors that a request can cause map to a status with the database's reason: a violated constraint
409, a value the column cannot hold 400; the database being unavailable (locked past its timeout,
disk full, unreachable) 503 with ``Retry-After``. Anything else stays a logged 500: a bug to fix.
"""

from __future__ import annotations

import logging
from typing import Final

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, DBAPIError, IntegrityError, OperationalError

from server.lab.api.validation import validation_errors

log = logging.getLogger(__name__)
_SHOWN_CHARS: Final = 300
# SQLite result codes of an OperationalError that the request's values caused.
_SQLITE_INPUT_ERRORS: Final = frozenset({"SQLITE_TOOBIG", "SQLITE_RANGE", "SQLITE_MISMATCH"})
RETRY_AFTER_S: Final = 5


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation_failed)
    app.add_exception_handler(IntegrityError, _database_refused)
    app.add_exception_handler(DataError, _database_refused)
    app.add_exception_handler(OperationalError, _database_refused)


def _validation_failed(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    return JSONResponse({"detail": validation_errors(exc.errors())}, status.HTTP_422_UNPROCESSABLE_CONTENT)


def _database_reason(exc: DBAPIError) -> str:
    return str(exc.orig if exc.orig is not None else exc).splitlines()[0][:_SHOWN_CHARS]


def _database_refused(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, DBAPIError)
    reason = _database_reason(exc)
    where = f"{request.method} {request.url.path}"
    if isinstance(exc, IntegrityError):
        log.info("%s: the database refused the change: %s", where, reason)
        detail = f"the database refused the change (a constraint of the stored data): {reason}"
        return JSONResponse({"detail": detail}, status.HTTP_409_CONFLICT)
    if isinstance(exc, DataError) or getattr(exc.orig, "sqlite_errorname", None) in _SQLITE_INPUT_ERRORS:
        log.info("%s: a value does not fit the database: %s", where, reason)
        detail = f"a value of the request does not fit the database: {reason}"
        return JSONResponse({"detail": detail}, status.HTTP_400_BAD_REQUEST)
    log.warning("%s: the database is unavailable: %s", where, reason)
    return JSONResponse(
        {"detail": f"the database is unavailable, retry later: {reason}"},
        status.HTTP_503_SERVICE_UNAVAILABLE,
        headers={"Retry-After": str(RETRY_AFTER_S)},
    )
