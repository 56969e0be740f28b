"""Imports run one way (STYLE.md habit 12): core <- station <- lab <- cli; adapters and the worker
only on core; analysis never on the lab. The contracts live in pyproject's [tool.importlinter]
(import-linter, which also sees function-local imports); this file runs them on the real tree,
checks that no two modules import each other through any chain (a cycle hidden in a
function-local import is still a cycle), and shows that a planted forbidden import and a planted
cycle are both caught."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("server", "robot_adapters", "policy_worker")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--config", str(root / "pyproject.toml")],
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def import_cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    cycles: list[list[str]] = []
    counter = 0
    for start in sorted(graph.modules):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.find_modules_directly_imported_by(start))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    parent = work[-1][0]
                    low[parent] = min(low[parent], low[node])
                if low[node] == index[node]:
                    group = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        group.append(member)
                        if member == node:
                            break
                    if len(group) > 1:
                        cycles.append(sorted(group))
    return cycles


def _planted_copy(tmp_path: Path) -> Path:
    for package in PACKAGES:
        shutil.copytree(ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return tmp_path


def test_the_contracts_hold_on_the_tree() -> None:
    result = _lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_no_import_cycles() -> None:
    graph = grimp.build_graph(*PACKAGES, cache_dir=None)
    assert import_cycles(graph) == []


def test_a_planted_forbidden_import_is_caught(tmp_path: Path) -> None:
    root = _planted_copy(tmp_path)
    protocol = root / "server" / "core" / "protocol.py"
    protocol.write_text(protocol.read_text() + "\n\ndef _planted():\n    from server.lab import db  # noqa\n")
    result = _lint_imports(root)
    assert result.returncode != 0
    assert "core imports nothing of the project BROKEN" in result.stdout
    assert "server.core.protocol -> server.lab.db" in result.stdout


@pytest.mark.parametrize(
    ("importer", "imported"),
    [("robot_adapters/fake.py", "server.station.recorder"), ("server/station/recorder.py", "server.lab.db")],
)
def test_each_layer_rule_catches_its_violation(tmp_path: Path, importer: str, imported: str) -> None:
    root = _planted_copy(tmp_path)
    path = root / importer
    path.write_text(path.read_text() + f"\n\nimport {imported}  # noqa\n")
    result = _lint_imports(root)
    assert result.returncode != 0, result.stdout
    assert f"-> {imported}" in result.stdout


def test_a_planted_cycle_is_caught(tmp_path: Path) -> None:
    root = _planted_copy(tmp_path)
    # A function-local import back from the kernel to the module that imports it.
    kernel = root / "server" / "core" / "arbitration_kernel.py"
    planted = "\n\ndef _planted():\n    from server.core import arbitration  # noqa\n"
    kernel.write_text(kernel.read_text() + planted)
    code = (
        "import grimp;"
        "from tests.test_import_graph import import_cycles;"
        "g = grimp.build_graph('server', cache_dir=None); print(import_cycles(g))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=root,
        env={"PYTHONPATH": f"{root}:{ROOT}", "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert "['server.core.arbitration', 'server.core.arbitration_kernel']" in result.stdout
