"""Disk faults for the recording tests: a small real filesystem (tmpfs) that fills up, or files whose
writes fail the way a full or broken disk makes them fail (a partial write, then ENOSPC; EIO; an
exception of any type), injected through ``open`` for files under one directory only."""

from __future__ import annotations

import builtins
import contextlib
import errno
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

_REAL_OPEN = builtins.open


class InjectedDisk:
    """``mode``: "ok", "full" (a partial write, then ENOSPC), "eio" or "raise" (a RuntimeError)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.mode = "ok"
        self.n_partial_writes = 0
        self.n_refused_writes = 0

    def open(self, file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        handle = _REAL_OPEN(file, mode, *args, **kwargs)
        writing = any(flag in mode for flag in "wxa+")
        if writing and isinstance(file, str | Path) and Path(file).is_relative_to(self.root):
            return _FaultyFile(handle, self)
        return handle


class _FaultyFile:
    def __init__(self, file: Any, disk: InjectedDisk) -> None:
        self._file = file
        self._disk = disk
        self._took_partial = False

    def write(self, data: Any) -> int:
        mode = self._disk.mode
        if mode == "raise":
            raise RuntimeError("injected: the file layer raised something unexpected")
        if mode == "eio":
            self._disk.n_refused_writes += 1
            raise OSError(errno.EIO, "Input/output error (injected)")
        if mode == "full":
            if not self._took_partial and len(data) > 1:  # what still fitted on the disk
                self._took_partial = True
                self._disk.n_partial_writes += 1
                return int(self._file.write(bytes(data[: len(data) // 2])))
            self._disk.n_refused_writes += 1
            raise OSError(errno.ENOSPC, "No space left on device (injected)")
        self._took_partial = False
        return int(self._file.write(data))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._file, name)

    def __enter__(self) -> _FaultyFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self._file.close()


class Disk:
    """A directory whose filesystem the test can fill and free (``kind``: "tmpfs" or "injected")."""

    def __init__(self, root: Path, kind: str, injected: InjectedDisk | None) -> None:
        self.root = root
        self.kind = kind
        self.injected = injected
        self._filler = root / "filler.bin"

    def fill(self) -> None:
        if self.injected is not None:
            self.injected.mode = "full"
            return
        with _REAL_OPEN(self._filler, "ab", buffering=0) as file:
            for size in (1 << 16, 1 << 12, 1):
                block = b"\0" * size
                while True:
                    try:
                        file.write(block)
                    except OSError as exc:
                        if exc.errno != errno.ENOSPC:
                            raise
                        break

    def free(self) -> None:
        if self.injected is not None:
            self.injected.mode = "ok"
            return
        self._filler.unlink()


@contextlib.contextmanager
def tmpfs(mount_point: Path, size_bytes: int) -> Iterator[bool]:
    """Mount a tmpfs of ``size_bytes`` at ``mount_point`` (root only); yields False if refused."""
    mount_point.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(mount_point)],
        capture_output=True,
        check=False,
    )
    if done.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], capture_output=True, check=False)


@pytest.fixture(params=["tmpfs", "injected"])
def small_disk(
    request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> Iterator[Disk]:
    """A 4 MB tmpfs where mounting is allowed; else (and always, as the second case) injected faults."""
    root = tmp_path / "disk"
    if request.param == "injected":
        root.mkdir()
        injected = InjectedDisk(root)
        monkeypatch.setattr(builtins, "open", injected.open)
        yield Disk(root, "injected", injected)
        return
    with tmpfs(root, 4 * 1024 * 1024) as mounted:
        if not mounted:
            pytest.skip("mounting a tmpfs is refused here (not root); the injected case covers this")
        yield Disk(root, "tmpfs", None)


@pytest.fixture
def injected_disk(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> InjectedDisk:
    root = tmp_path / "disk"
    root.mkdir()
    disk = InjectedDisk(root)
    monkeypatch.setattr(builtins, "open", disk.open)
    return disk
