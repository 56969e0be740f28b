"""The policies of ``blendagger study-sim``: given checkpoints, or two trained on first use.

``--policy NAME=CHECKPOINT`` (repeated) names checkpoints directly. Without one, the command
records scripted demonstrations of the task (``robot_adapters.demos.record_demos``, into
``<cache>/demos/<task>``, shared with ``blendagger up``) and trains the two recipes of
:data:`DEFAULT_RECIPES` with ``blendagger train --preset cpu-small`` in a subprocess, as ``up``
does (``server.cli.commands.ensure_default_checkpoint``). Each lands in
``<cache>/checkpoints/study-sim-<task>-<label>`` with a ``.complete`` marker naming the
checkpoint, so later runs reuse it.

The two recipes differ only in how much they learn from: 20 demonstrations and 300 gradient
steps, and the first 5 of the same demonstrations with 100 steps. Both are far shorter than
``up``'s default (2000 steps): on the shared 2-core development machine one cpu-small step took
about 3 s, so these sizes are what fits there. They were fixed before any study ran, from the
training speed alone, and never chosen from a study's outcomes.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Final

log = logging.getLogger("blendagger.study_sim")


@dataclass(frozen=True)
class PolicyRecipe:
    """A checkpoint trained from the first ``n_demos`` demonstrations for ``num_steps`` steps."""

    label: str
    n_demos: int
    num_steps: int

    def __post_init__(self) -> None:
        if not self.label or "|" in self.label or "=" in self.label:
            raise ValueError(f"recipe label {self.label!r}: non-empty, without '|' or '='")
        if self.n_demos < 1 or self.num_steps < 1:
            raise ValueError("n_demos and num_steps must be >= 1")


DEFAULT_RECIPES: Final = (
    PolicyRecipe("demos20", n_demos=20, num_steps=300),
    PolicyRecipe("demos5", n_demos=5, num_steps=100),
)


def parse_policy(text: str) -> tuple[str, Path]:
    """``NAME=CHECKPOINT`` -> (name, path); the checkpoint folder must hold ``config.json``."""
    name, sep, path_text = text.partition("=")
    name = name.strip()
    if not sep or not name or not path_text.strip():
        raise ValueError(f"--policy {text!r}: expected NAME=CHECKPOINT")
    if "|" in name:
        raise ValueError(f"--policy {text!r}: a name may not contain '|'")
    path = Path(path_text.strip()).expanduser().resolve()
    if not (path / "config.json").is_file():
        raise ValueError(f"--policy {text!r}: {path} is not a checkpoint folder (no config.json)")
    return name, path


def study_policies(specs: tuple[str, ...], cache_dir: Path, task: str) -> tuple[tuple[str, Path], ...]:
    """The study's (label, checkpoint) pairs: the ``--policy`` specs, else the default recipes."""
    if specs:
        chosen = tuple(parse_policy(spec) for spec in specs)
        names = [name for name, _ in chosen]
        if len(set(names)) != len(names):
            raise ValueError(f"--policy names must be distinct, got {', '.join(names)}")
        return chosen
    return tuple((r.label, ensure_recipe_checkpoint(cache_dir, task, r)) for r in DEFAULT_RECIPES)


def ensure_recipe_checkpoint(cache_dir: Path, task: str, recipe: PolicyRecipe) -> Path:
    """The cached checkpoint of ``recipe``; records demos and trains it on first use."""
    out = cache_dir / "checkpoints" / f"study-sim-{task}-{recipe.label}"
    done = out / ".complete"
    if done.exists():
        return Path(done.read_text(encoding="utf-8").strip())
    data = demo_subset(cache_dir, task, recipe.n_demos)
    log.info("training %s (%d demos, %d steps) into %s", recipe.label, recipe.n_demos, recipe.num_steps, out)
    exe = shutil.which("blendagger")
    command = [
        *([exe] if exe else [sys.executable, "-m", "server.cli.main"]),
        "train",
        "--data-dirs",
        str(data),
        "--output-dir",
        str(out),
        "--preset",
        "cpu-small",
        "--num-steps",
        str(recipe.num_steps),
        "--torch-threads",
        str(max(1, (os.cpu_count() or 2) - 1)),
        "--no-progress",
    ]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"training {recipe.label} failed ({result.returncode}):\n{result.stderr[-4000:]}")
    checkpoint = out
    for line in result.stdout.splitlines():
        if line.startswith("checkpoint:"):
            checkpoint = Path(line.split(":", 1)[1].strip())
    done.write_text(str(checkpoint.resolve()), encoding="utf-8")
    return checkpoint.resolve()


def demo_subset(cache_dir: Path, task: str, n_demos: int) -> Path:
    """A folder with the first ``n_demos`` demonstrations (by seed) of ``<cache>/demos/<task>``,
    recording the missing ones; a subset is hard links in ``<cache>/demos/<task>-first<n>``."""
    from robot_adapters.demos import record_demos

    demos = cache_dir / "demos" / task
    have = sorted(demos.glob("*.episode")) if demos.exists() else []
    if len(have) < n_demos:
        log.info("recording %d scripted %s demonstrations into %s", n_demos - len(have), task, demos)
        record_demos(task, n_demos - len(have), demos, seed=_next_seed(have, task))
        have = sorted(demos.glob("*.episode"))
    if len(have) == n_demos:
        return demos
    subset = demos.with_name(f"{task}-first{n_demos}")
    subset.mkdir(parents=True, exist_ok=True)
    for path in have[:n_demos]:  # names start demo_<task>_s<seed>: sorted by seed
        target = subset / path.name
        if not target.exists():
            os.link(path, target)
    return subset


def _next_seed(have: list[Path], task: str) -> int:
    """The seed after the highest recorded one (names ``demo_<task>_s<seed>_<id>.episode``)."""
    prefix = f"demo_{task}_s"
    seeds = [int(p.name[len(prefix) :].split("_", 1)[0]) for p in have if p.name.startswith(prefix)]
    return max(seeds, default=-1) + 1
