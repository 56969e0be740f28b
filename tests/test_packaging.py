"""Packaging: the robot side imports no torch or FastAPI; the console script works."""

from __future__ import annotations

import subprocess
import sys


def _modules_after(statement: str) -> set[str]:
    code = f"import sys; {statement}; print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return set(out.stdout.split())


def test_importing_server_does_not_import_torch():
    modules = _modules_after(
        "import server, server.core.arbitration, server.core.protocol, server.core.episode_format,"
        " server.core.policy"
    )
    assert "torch" not in modules
    assert "fastapi" not in modules


def test_importing_robot_adapters_does_not_import_torch():
    assert "torch" not in _modules_after("import robot_adapters")


def test_cli_help_and_version():
    out = subprocess.run(
        [sys.executable, "-m", "server.cli.main", "--help"], check=True, capture_output=True, text=True
    )
    assert "version" in out.stdout
    version = subprocess.run(
        [sys.executable, "-m", "server.cli.main", "version"], check=True, capture_output=True, text=True
    )
    assert version.stdout.startswith("blendagger ")


def test_cli_help_does_not_import_torch():
    assert "torch" not in _modules_after("from server.cli.main import main; main(['--help'])")
