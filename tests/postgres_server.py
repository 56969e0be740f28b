"""A throwaway PostgreSQL server for the tests that need one (``postgres_url`` fixture).

``$BLENDAGGER_TEST_POSTGRES_URL`` names an existing disposable database; otherwise the fixture
starts a private cluster with Debian's server binaries (``initdb`` + ``pg_ctl``, installed by
``./dev test`` when it runs as root) in a temporary folder, listening only on a Unix socket there,
and stops it at the end of the session. PostgreSQL refuses to run as root, so as root the cluster
runs as the ``postgres`` user the Debian package creates. Without the binaries the tests skip
and say how to get them.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

PG_URL_ENV = "BLENDAGGER_TEST_POSTGRES_URL"
DATABASE = "blendagger_test"


def _server_binaries() -> Path | None:
    for candidate in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if (Path(candidate) / "initdb").exists() and (Path(candidate) / "pg_ctl").exists():
            return Path(candidate)
    found = shutil.which("initdb")
    return Path(found).parent if found else None


def _as_server_user(command: list[str]) -> list[str]:
    if os.geteuid() != 0:
        return command
    return ["runuser", "-u", "postgres", "--", *command]


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    url = os.environ.get(PG_URL_ENV)
    if url:
        yield url
        return
    binaries = _server_binaries()
    if binaries is None:
        pytest.skip(
            f"no PostgreSQL server binaries (apt-get install postgresql; ./dev test does it as root) "
            f"and {PG_URL_ENV} unset"
        )
    root = Path(tempfile.mkdtemp(prefix="blendagger-pg-"))
    data, socket_dir = root / "data", root / "socket"
    socket_dir.mkdir()
    if os.geteuid() == 0:
        shutil.chown(root, "postgres")
        shutil.chown(socket_dir, "postgres")
    try:
        subprocess.run(
            _as_server_user([str(binaries / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres"]),
            check=True,
            capture_output=True,
            text=True,
            timeout=120,
        )
        options = f"-k {socket_dir} -c listen_addresses='' -c fsync=off -p 5432"
        subprocess.run(
            _as_server_user(
                [
                    str(binaries / "pg_ctl"),
                    "-D",
                    str(data),
                    "-o",
                    options,
                    "-w",
                    "-l",
                    str(root / "log"),
                    "start",
                ]
            ),
            check=True,
            capture_output=True,
            text=True,
            timeout=120,
        )
        subprocess.run(
            _as_server_user([str(binaries / "createdb"), "-h", str(socket_dir), "-U", "postgres", DATABASE]),
            check=True,
            capture_output=True,
            text=True,
            timeout=120,
        )
    except subprocess.CalledProcessError as exc:
        log = (root / "log").read_text() if (root / "log").exists() else ""
        shutil.rmtree(root, ignore_errors=True)
        raise RuntimeError(f"could not start PostgreSQL: {exc.stderr}{log}") from exc
    try:
        yield f"postgresql+psycopg://postgres@/{DATABASE}?host={socket_dir}"
    finally:
        subprocess.run(
            _as_server_user([str(binaries / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"]),
            check=False,
            capture_output=True,
            timeout=60,
        )
        shutil.rmtree(root, ignore_errors=True)
