"""Record framing of episode files, and an append-only file that never keeps a torn record.

    record := u32 little-endian payload length | u32 CRC32 of payload | payload (msgpack)

:class:`RecordFile` appends whole records and fsyncs each one. Whatever interrupts an append (a
partial write, a full disk, an I/O error, a failed fsync), it cuts the file back to the end of its
last good record before raising, so the next append (a retry once space is back) continues a
file that reads to its end. Only a crash of the process can leave a torn final record (the
reader stops there, and recovery cuts it); nothing ever rewrites a good record.
"""

from __future__ import annotations

import errno
import os
import struct
import zlib
from pathlib import Path
from typing import Any, Final

from server.core.protocol import packb

RECORD_HEAD: Final = struct.Struct("<II")
MAX_RECORD_BYTES: Final = 256 * 1024 * 1024
_DISK_FULL_ERRNOS: Final = frozenset({errno.ENOSPC, errno.EDQUOT})


def encode_record(payload: dict[str, Any]) -> bytes:
    body = packb(payload)
    return RECORD_HEAD.pack(len(body), zlib.crc32(body)) + body


class RecordWriteError(OSError):
    """An append failed; the file still ends at its last good record unless ``torn``."""

    def __init__(self, cause: OSError, torn: bool) -> None:
        code = cause.errno if cause.errno is not None else errno.EIO
        name = errno.errorcode.get(code, str(code))
        detail = "disk full" if code in _DISK_FULL_ERRNOS else (cause.strerror or str(cause))
        where = (
            "cut back to its last good record"
            if not torn
            else "NOT cut back (it will be before the next write)"
        )
        super().__init__(code, f"{detail} ({name}); the file is {where}")
        self.torn = torn

    @property
    def disk_full(self) -> bool:
        return self.errno in _DISK_FULL_ERRNOS


class RecordFile:
    """An exclusively created file of records; one owner thread calls it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "xb", buffering=0)  # noqa: SIM115 - owned until close()
        self.good_bytes = 0  # the file's length up to the end of its last good record
        self._torn = False  # bytes after good_bytes could not be cut off yet

    @property
    def closed(self) -> bool:
        return self._file.closed

    def append(self, record: bytes) -> None:
        """Write ``record`` whole and fsync it, or raise with the file cut back to ``good_bytes``."""
        if self._torn:
            self._cut_back()
            if self._torn:
                raise RecordWriteError(OSError(errno.EIO, "cannot truncate the torn tail"), torn=True)
        view = memoryview(record)
        written = 0
        try:
            while written < len(view):
                n = self._file.write(view[written:])  # a full disk may take only part of it
                if not n:
                    raise OSError(errno.EIO, "write() took no bytes")
                written += n
            os.fsync(self._file.fileno())
        except BaseException as exc:
            self._torn = True
            self._cut_back()
            if isinstance(exc, OSError):
                raise RecordWriteError(exc, self._torn) from exc
            raise
        self.good_bytes += len(view)

    def close(self) -> None:
        """Close the file (after cutting a torn tail, when that is possible)."""
        if self._file.closed:
            return
        if self._torn:
            self._cut_back()
        self._file.close()

    def close_and_remove_if_empty(self) -> bool:
        """Close; remove the file if it holds no record (it was created by this writer). True if removed."""
        self.close()
        if self.good_bytes:
            return False
        try:
            if self.path.stat().st_size == 0:
                self.path.unlink()
                return True
        except OSError:
            pass
        return False

    def _cut_back(self) -> None:
        try:
            self._file.truncate(self.good_bytes)  # shrinking a file works on a full disk
            self._file.seek(self.good_bytes)
            os.fsync(self._file.fileno())
        except OSError:
            return  # still torn: the next append or close tries again
        self._torn = False
