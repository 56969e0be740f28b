"""Wall-time estimate of an experiment on a cluster, from measured per-stage costs.

``estimate_wall_s`` gives each step of ``steps.graph(config)`` a duration (simulated ticks x
seconds per tick for demos, collection and evaluation shares; gradient steps x seconds per step
for training) and replays the graph on G GPUs and C CPUs with greedy list scheduling in graph
order (what the Ray executor does: a step starts once its dependencies are done and its
resources are free). Used by bench/experiment_scaling.py; the assumptions are returned with it.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

from server.experiment.config import ExperimentConfig
from server.experiment.steps import graph


@dataclass(frozen=True)
class StageCosts:
    """Measured costs, in seconds."""

    demo_tick_s: float
    collect_tick_s: float
    eval_tick_s: float
    cpu_train_step_s: float  # for the record: the paper estimate takes a GPU step time instead
    task_startup_s: float = 0.0  # a simulation task's start: process, imports, station, policy


@dataclass(frozen=True)
class _Task:
    key: str
    deps: tuple[str, ...]
    parts: tuple[float, ...]  # durations of its tasks (evaluation: one per rollout share)
    gpu: bool


def stage_of(key: str) -> str | None:
    """demos, base_train, collect, fine_tune or evaluate (None: the report)."""
    if key == "demos":
        return "demos"
    if key == "base/train":
        return "base_train"
    for stage in ("collect", "fine_tune", "evaluate"):
        if key.endswith(f"/{stage}"):
            return stage
    return None


def _fine_tune_steps(config: ExperimentConfig, round_index: int, horizon: int) -> int:
    from policy_worker.config import preset

    if config.finetune_steps is not None:
        return config.finetune_steps
    chosen = preset(config.policy_preset)
    anchors = (config.n_demos + round_index * config.episodes_per_round) * horizon
    return math.ceil(int(chosen.finetune_epochs) * anchors / int(chosen.finetune_batch_size))


def _tasks(
    config: ExperimentConfig, costs: StageCosts, horizon: int, gpu_step_s: float, render: float
) -> list[_Task]:
    shares = min(config.eval_workers, config.eval_rollouts)
    per_share = math.ceil(config.eval_rollouts / shares)
    up = costs.task_startup_s
    tasks = []
    for step in graph(config):
        stage = stage_of(step.key)
        if stage == "demos":
            parts: tuple[float, ...] = (config.n_demos * horizon * costs.demo_tick_s * render,)
        elif stage == "base_train":
            parts = (config.base_train_steps * gpu_step_s,)
        elif stage == "collect":
            parts = (up + config.episodes_per_round * horizon * costs.collect_tick_s * render,)
        elif stage == "fine_tune":
            round_index = int(step.key.split("/round_")[1].split("/")[0])
            parts = (_fine_tune_steps(config, round_index, horizon) * gpu_step_s,)
        else:
            parts = tuple(up + per_share * horizon * costs.eval_tick_s * render for _ in range(shares))
        tasks.append(_Task(step.key, step.deps, parts, stage in ("base_train", "fine_tune")))
    return tasks


def simulate(tasks: list[_Task], gpus: int, cpus: int) -> float:
    """Makespan of greedy list scheduling: a GPU task holds 1 GPU + 1 CPU, the others 1 CPU."""
    if cpus < 1 or (gpus < 1 and any(t.gpu for t in tasks)):
        raise ValueError("the cluster needs >= 1 CPU, and >= 1 GPU for training")
    left = {t.key: len(t.parts) for t in tasks}
    done: set[str] = set()
    released: set[str] = set()
    queue: list[tuple[str, float, bool]] = []
    running: list[tuple[float, int, str, bool]] = []
    now, free_cpu, free_gpu, seq = 0.0, cpus, gpus, 0
    while True:
        for task in tasks:
            if task.key not in released and set(task.deps) <= done:
                released.add(task.key)
                queue.extend((task.key, d, task.gpu) for d in task.parts)
        waiting = []
        for key, duration, gpu in queue:
            if free_cpu >= 1 and (not gpu or free_gpu >= 1):
                free_cpu -= 1
                free_gpu -= 1 if gpu else 0
                heapq.heappush(running, (now + duration, seq, key, gpu))
                seq += 1
            else:
                waiting.append((key, duration, gpu))
        queue = waiting
        if not running:
            break
        now, _, key, gpu = heapq.heappop(running)
        free_cpu += 1
        free_gpu += 1 if gpu else 0
        left[key] -= 1
        if left[key] == 0:
            done.add(key)
    if len(done) != len(tasks):
        raise ValueError("the graph has steps that never become ready")
    return now


def estimate_wall_s(
    config: ExperimentConfig,
    costs: StageCosts,
    *,
    gpus: int,
    cpus: int,
    gpu_step_s: float,
    render_factor: float,
) -> tuple[float, list[str]]:
    """Estimated wall time of ``config`` and the assumptions behind it."""
    from robot_adapters.tasks import task_def

    horizon = config.max_episode_ticks or int(task_def(config.task).horizon_steps)
    wall = simulate(_tasks(config, costs, horizon, gpu_step_s, render_factor), gpus, cpus)
    notes = [
        f"every episode runs its full horizon ({horizon} ticks; successes end earlier: an upper bound)",
        "seconds per tick of collection and evaluation from the smoke episodes' own start and end "
        "times (demos: the step's time per tick), plus a measured start-up per collection or "
        "evaluation-share task, the ticks times the render factor for the paper's 3 cameras at 128 px "
        f"({render_factor}x, assumed, not measured here)",
        f"a paper-sim gradient step takes {gpu_step_s} s on one GPU (assumed: no GPU was measured)",
        "fine-tuning steps = the preset's epochs x anchors (every recorded tick) / fine-tune batch",
        "a training task holds one GPU and one CPU; a simulation task one CPU (policy inference on "
        "CPU); scheduling is greedy in graph order, with no start-up or transfer cost",
    ]
    return wall, notes
