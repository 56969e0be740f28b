"""Speed-up of the Ray executor with 1 vs 2 worker CPUs on the smoke profile, per-stage times,
and the paper profile's wall time on N GPUs estimated from them.

Run: MUJOCO_GL=egl .venv/bin/python bench/experiment_scaling.py --out /tmp/scaling
     (add --prefix-from DIR: a smoke folder whose demos and base/train are done, to skip them)

Each run starts from the same folder holding the demos and the base checkpoint (made once, by
the local executor; ``--prefix-from`` copies them), so the timed part is the graph from
base/evaluate on: the base evaluation and the two lineages' collection, fine-tuning and
evaluation, where the parallelism is. The wall time counts the executor only (not the report).

The paper estimate (``estimate``) replays the paper profile's step graph on a simulated cluster
of N GPUs and C CPUs, each step taking a duration scaled from the measured ones. Its assumptions
are printed with it (and in docs/results/ray-scaling.md).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

from server.core.episode_reader import read_header_footer
from server.experiment.config import ExperimentConfig, profile
from server.experiment.executors import LocalExecutor
from server.experiment.runner import ExperimentRunner, Ledger
from server.experiment.scaling_model import StageCosts, estimate_wall_s, stage_of
from server.experiment.steps import Step

PREFIX = ("demos", "base/train")


class _PrefixDone(Exception):
    pass


class _PrefixExecutor(LocalExecutor):
    """Runs the demos and base training locally, then stops the runner."""

    def run(self, runner: ExperimentRunner, steps: list[Step], ledger: Ledger) -> None:
        super().run(runner, [s for s in steps if s.key in PREFIX], ledger)
        raise _PrefixDone


class _TimedExecutor:
    def __init__(self, inner: Any) -> None:
        self.inner, self.wall_s = inner, 0.0

    def run(self, runner: ExperimentRunner, steps: list[Step], ledger: Ledger) -> None:
        started = time.monotonic()
        self.inner.run(runner, steps, ledger)
        self.wall_s = time.monotonic() - started


def make_prefix(config: ExperimentConfig, folder: Path, source: Path | None) -> None:
    if source is not None:
        folder.mkdir(parents=True)
        shutil.copy(source / "config.json", folder / "config.json")
        shutil.copytree(source / "demos", folder / "demos")
        shutil.copytree(source / "base" / "checkpoint", folder / "base" / "checkpoint")
        steps = json.loads((source / "ledger.json").read_text())["steps"]
        kept = {k: v for k, v in steps.items() if k in PREFIX}
        if kept.keys() != set(PREFIX):
            raise SystemExit(f"{source} has not finished {PREFIX}")
        (folder / "ledger.json").write_text(json.dumps({"steps": kept}, indent=1))
        return
    with contextlib.suppress(_PrefixDone):
        ExperimentRunner(config, folder, progress=print).run(_PrefixExecutor())


def timed_ray_run(config: ExperimentConfig, prefix: Path, folder: Path, cpus: int) -> float:
    import ray

    from server.experiment.ray_executor import RayExecutor

    shutil.copytree(prefix, folder)
    for attempt in range(3):  # Ray gives its raylet 30 s to start: too short on a loaded machine
        try:
            ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
            break
        except Exception as exc:
            print(f"ray.init failed ({exc}); retrying")
            ray.shutdown()
            if attempt == 2:
                raise
    try:
        timed = _TimedExecutor(RayExecutor())
        ExperimentRunner(config, folder, progress=print).run(timed)
    finally:
        ray.shutdown()
    return timed.wall_s


def _episodes(folder: Path) -> tuple[int, float]:
    """Ticks and seconds (header's start to footer's end, wall clock) of the episodes in ``folder``."""
    ticks, seconds = 0, 0.0
    for path in folder.glob("*.episode"):
        header, footer = read_header_footer(path)
        if footer is not None:
            ticks += footer.n_ticks
            seconds += footer.ended_unix_s - header.created_unix_s
    return ticks, seconds


def _episode_folder(folder: Path, key: str) -> Path:
    """Where the episodes of a collect or evaluate step are (server.experiment.paths)."""
    if key == "base/evaluate":
        return folder / "base" / "evaluation"
    parent = folder / "methods" / key.rsplit("/", 1)[0]
    return parent / ("episodes" if key.endswith("/collect") else "evaluation")


def measured_costs(folder: Path, prefix_ledger: dict[str, Any]) -> StageCosts:
    """Seconds per simulated tick and per task start-up (from the episodes' own start and end
    times, so time a task spent queued for a CPU is not counted), and per gradient step."""
    steps = {**Ledger.open(folder / "ledger.json").steps, **prefix_ledger}
    config = ExperimentConfig.from_json(json.loads((folder / "config.json").read_text()))
    demo_ticks, _ = _episodes(folder / "demos")  # demos record their times afterwards: use the step's
    sim = {"collect": [0, 0.0], "evaluate": [0, 0.0]}
    startups: list[float] = []
    train = [0.0, 0]
    for key, value in steps.items():
        stage = stage_of(key)
        if stage in sim:
            ticks, seconds = _episodes(_episode_folder(folder, key))
            sim[stage][0] += ticks
            sim[stage][1] += seconds
            if stage == "collect":  # one task: its time less its episodes' is the start-up
                startups.append(float(value["seconds"]) - seconds)
        elif stage in ("base_train", "fine_tune"):
            train[0] += float(value["seconds"])
            train[1] += config.base_train_steps if stage == "base_train" else int(config.finetune_steps or 1)
    return StageCosts(
        demo_tick_s=float(steps["demos"]["seconds"]) / max(demo_ticks, 1),
        collect_tick_s=sim["collect"][1] / max(sim["collect"][0], 1),
        eval_tick_s=sim["evaluate"][1] / max(sim["evaluate"][0], 1),
        cpu_train_step_s=train[0] / max(train[1], 1),
        task_startup_s=sum(startups) / max(len(startups), 1),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="working folder (must not exist)")
    parser.add_argument("--prefix-from", type=Path, default=None, help="smoke folder with demos, base/train")
    parser.add_argument("--task", default="lift")
    parser.add_argument("--gpus", type=int, nargs="+", default=[1, 2, 4, 8], help="N of the estimate")
    parser.add_argument("--cpus-per-gpu", type=int, default=8, help="CPU cores per GPU of the estimate")
    parser.add_argument(
        "--gpu-step-s", type=float, default=0.1, help="ASSUMED s per paper-sim gradient step on one GPU"
    )
    parser.add_argument(
        "--render-factor",
        type=float,
        default=3.0,
        help="ASSUMED cost of a 3-camera 128 px tick over a low-dim one",
    )
    parser.add_argument(
        "--estimate-only", action="store_true", help="no runs: the figures of --out's finished runs"
    )
    args = parser.parse_args()
    config = profile("smoke", args.task)
    prefix = args.out / "prefix"
    if not args.estimate_only:
        make_prefix(config, prefix, args.prefix_from)
    prefix_ledger = {k: v for k, v in Ledger.open(prefix / "ledger.json").steps.items() if k in PREFIX}
    walls_file = args.out / "walls.json"
    walls = {int(k): v for k, v in json.loads(walls_file.read_text()).items()} if args.estimate_only else {}
    for cpus in (1, 2):
        if not args.estimate_only:
            walls[cpus] = timed_ray_run(config, prefix, args.out / f"cpus_{cpus}", cpus)
            walls_file.write_text(json.dumps(walls))
        print(f"ray, {cpus} worker CPU(s): {walls[cpus]:.0f} s (base/evaluate .. last evaluation)")
    print(f"speed-up of 2 worker CPUs over 1: {walls[1] / walls[2]:.2f}x")
    for cpus in (1, 2):
        steps = Ledger.open(args.out / f"cpus_{cpus}" / "ledger.json").steps
        for key, value in {**prefix_ledger, **steps}.items():
            if key != "report":
                print(f"  {cpus} CPU(s)  {key:40s} {float(value['seconds']):7.1f} s")
    costs = measured_costs(args.out / "cpus_1", prefix_ledger)  # one task at a time: no contention
    print(f"measured (1 CPU): {costs}")
    paper = profile("paper", args.task)
    for n in args.gpus:
        wall_s, notes = estimate_wall_s(
            paper,
            costs,
            gpus=n,
            cpus=n * args.cpus_per_gpu,
            gpu_step_s=args.gpu_step_s,
            render_factor=args.render_factor,
        )
        print(f"paper profile on {n} GPU(s), {n * args.cpus_per_gpu} CPUs: {wall_s / 3600:.1f} h")
    for note in notes:
        print(f"  assumption: {note}")


if __name__ == "__main__":
    main()
