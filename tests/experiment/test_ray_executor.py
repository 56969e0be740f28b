"""The experiment's step graph (no Ray) and the Ray executor on a local cluster.

The Ray part compares the session's local ``smoke`` run (``conftest.py``, both methods) with one
on a local Ray cluster (2 CPUs) of the HG-DAgger lineage alone (``RAY_METHODS``: every kind of
step, a third fewer Ray tasks, each a fresh worker process), killed in the middle of its
fine-tuning step and then resumed. Every step of the resumed Ray run must record what the same
step of the local run records, for the same seeds: results with the run's folder, episode ids
(random suffixes) and checkpoint ids (a random suffix) normalised away, and the same checkpoint
weights. That the steps of one lineage do not depend on another's is part of what is checked.
"""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from server.experiment.config import ExperimentConfig, profile
from server.experiment.steps import Resources, Step, StepGraphError, check_graph, graph, ready
from tests.experiment.conftest import SMOKE_METHODS

# ------------------------------------------------------------------ the graph (no Ray)


def _two_round_config(**overrides: Any) -> ExperimentConfig:
    from dataclasses import replace

    return replace(
        profile("smoke", "lift", ("blendagger", "hg_dagger")), rounds=2, training_seeds=(3, 4), **overrides
    )


def test_graph_lists_the_runners_steps_in_its_order() -> None:
    keys = [s.key for s in graph(_two_round_config())]
    expected = ["demos", "base/train", "base/evaluate"]
    for method in ("blendagger", "hg_dagger"):
        for r in (1, 2):
            expected.append(f"{method}/round_{r}/collect")
            for seed in (3, 4):
                expected += [
                    f"{method}/round_{r}/seed_{seed}/fine_tune",
                    f"{method}/round_{r}/seed_{seed}/evaluate",
                ]
    assert keys == expected


def test_graph_dependencies_follow_the_data() -> None:
    steps = {s.key: s for s in graph(_two_round_config())}
    assert steps["demos"].deps == ()
    assert steps["base/train"].deps == ("demos",)
    assert steps["base/evaluate"].deps == ("base/train",)
    assert steps["hg_dagger/round_1/collect"].deps == ("base/train",)
    # round 2 collects with round 1's checkpoint of the first training seed, not the second
    assert steps["hg_dagger/round_2/collect"].deps == ("hg_dagger/round_1/seed_3/fine_tune",)
    assert set(steps["hg_dagger/round_2/seed_4/fine_tune"].deps) == {
        "hg_dagger/round_2/collect",
        "base/train",
    }
    assert steps["hg_dagger/round_2/seed_4/evaluate"].deps == ("hg_dagger/round_2/seed_4/fine_tune",)
    assert steps["hg_dagger/round_2/seed_4/evaluate"].rollout_shares == 2  # eval_workers of smoke
    assert steps["hg_dagger/round_2/collect"].rollout_shares == 0


def test_lineages_and_seeds_become_ready_together() -> None:
    steps = graph(_two_round_config())
    after_base = ready(steps, {"demos", "base/train"}, set())
    assert [s.key for s in after_base] == [
        "base/evaluate",
        "blendagger/round_1/collect",
        "hg_dagger/round_1/collect",
    ]
    done = {"demos", "base/train", "blendagger/round_1/collect"}
    started = {"base/evaluate", "hg_dagger/round_1/collect"}
    assert [s.key for s in ready(steps, done, started)] == [
        "blendagger/round_1/seed_3/fine_tune",
        "blendagger/round_1/seed_4/fine_tune",
    ]


def test_training_asks_for_a_gpu_only_on_cuda() -> None:
    cpu = {s.key: s.resources for s in graph(_two_round_config())}
    cuda = {s.key: s.resources for s in graph(_two_round_config(train_device="cuda"))}
    assert cpu["base/train"] == Resources(cpus=1.0, gpus=0.0)
    assert cuda["base/train"] == cuda["blendagger/round_2/seed_4/fine_tune"] == Resources(cpus=1.0, gpus=1.0)
    assert cuda["blendagger/round_1/collect"].gpus == 0 and cuda["base/evaluate"].gpus == 0


def test_bad_graphs_and_devices_are_refused() -> None:
    from operator import methodcaller

    from server.experiment.config import ExperimentConfigError

    action = methodcaller("_record_demos")
    with pytest.raises(StepGraphError, match="depends on"):
        check_graph([Step("a", ("b",), Resources(), action), Step("b", (), Resources(), action)])
    with pytest.raises(StepGraphError, match="twice"):
        check_graph([Step("a", (), Resources(), action), Step("a", (), Resources(), action)])
    with pytest.raises(ExperimentConfigError, match="train_device"):
        _two_round_config(train_device="tpu")


# ------------------------------------------------------------------ Ray, local cluster

KILLED = "hg_dagger/round_1/seed_0/fine_tune"
RAY_METHODS = ("hg_dagger",)


@pytest.fixture(scope="module")
def ray_cluster() -> Any:
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False)
    yield ray
    ray.shutdown()


def _kill_once_training(out: Path, ray: Any) -> Any:
    """An ``on_submit`` that force-cancels KILLED once its first loss row is written."""

    def on_submit(step: Step, ref: Any) -> None:
        if step.key != KILLED:
            return
        losses = out / "methods" / "hg_dagger" / "round_1" / "seed_0" / "checkpoint" / "losses.csv"

        def kill() -> None:
            deadline = time.monotonic() + 900
            while not losses.exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            ray.cancel(ref, force=True)

        threading.Thread(target=kill, daemon=True).start()

    return on_submit


@pytest.fixture(scope="module")
def runs(
    ray_cluster: Any, smoke_run: tuple[Path, Any], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Any]:
    from server.experiment.ray_executor import RayExecutor
    from server.experiment.runner import ExperimentError, ExperimentRunner, Ledger

    config = profile("smoke", "lift", RAY_METHODS)
    local = smoke_run[0]  # the session's local run (tests/experiment/conftest.py)
    out = tmp_path_factory.mktemp("ray")
    with pytest.raises(ExperimentError, match=KILLED):
        ExperimentRunner(config, out).run(RayExecutor(on_submit=_kill_once_training(out, ray_cluster)))
    after_kill = dict(Ledger.open(out / "ledger.json").steps)
    messages: list[str] = []
    ExperimentRunner(config, out, progress=messages.append).run(RayExecutor())
    return {"local": local, "ray": out, "after_kill": after_kill, "resume_messages": messages}


def _normalised(value: Any, root: Path) -> Any:
    if isinstance(value, dict):
        return {
            k: (v.rsplit("-", 1)[0] if k.endswith("checkpoint_id") and v else _normalised(v, root))
            for k, v in value.items()
            if k != "episode_id"
        }
    if isinstance(value, list):
        return [_normalised(v, root) for v in value]
    if isinstance(value, str):
        return value.replace(str(root), "<out>")
    return value


def _results(out: Path) -> dict[str, Any]:
    from server.experiment.runner import Ledger

    steps = Ledger.open(out / "ledger.json").steps
    return {k: _normalised(v["result"], out) for k, v in steps.items() if k != "report"}


@pytest.mark.slow
@pytest.mark.timeout(3600)  # two smoke runs and a resume; the fixture's time counts here
def test_ray_records_the_local_executors_results(runs: dict[str, Any]) -> None:
    local, remote = _results(runs["local"]), _results(runs["ray"])
    ray_steps = {s.key for s in graph(profile("smoke", "lift", RAY_METHODS))}
    assert remote.keys() == ray_steps and ray_steps < local.keys()
    for key in remote:
        assert remote[key] == local[key], key
    collected = remote["hg_dagger/round_1/collect"]["episodes"]
    assert [e["seed"] for e in collected] == [100_000 + 1_000 + i for i in range(2)]


@pytest.mark.slow
@pytest.mark.timeout(3600)  # two smoke runs and a resume; the fixture's time counts here
def test_ray_checkpoints_have_the_local_weights(runs: dict[str, Any]) -> None:
    import torch

    checkpoints = sorted(runs["ray"].glob("**/checkpoint/weights.pt"))
    assert len(checkpoints) == 2  # base, hg_dagger round 1
    for checkpoint in checkpoints:
        relative = checkpoint.relative_to(runs["ray"])
        ours = torch.load(checkpoint, weights_only=True)
        theirs = torch.load(runs["local"] / relative, weights_only=True)
        assert ours.keys() == theirs.keys() and ours, relative
        for name, tensor in theirs.items():
            assert torch.equal(ours[name], tensor), f"{relative}: {name}"


@pytest.mark.slow
@pytest.mark.timeout(3600)  # two smoke runs and a resume; the fixture's time counts here
def test_a_killed_step_is_not_recorded_and_the_resume_runs_only_what_is_missing(runs: dict[str, Any]) -> None:
    after_kill, messages = runs["after_kill"], runs["resume_messages"]
    assert "base/train" in after_kill and KILLED not in after_kill
    started = {m.split("] ", 1)[1].removesuffix(" ... (ray task)") for m in messages if "... (ray task)" in m}
    assert KILLED in started
    assert not started & after_kill.keys()
    # the killed step left a partial checkpoint folder; the resumed one is whole
    assert (runs["ray"] / "methods/hg_dagger/round_1/seed_0/checkpoint/weights.pt").exists()


def test_a_node_without_the_folder_is_a_clear_error(ray_cluster: Any, tmp_path: Path) -> None:
    from server.experiment.ray_executor import SharedStorageError, _check_nodes

    (tmp_path / "config.json").write_text("{}")
    _check_nodes(str(tmp_path))  # every node sees it
    shutil.rmtree(tmp_path)
    with pytest.raises(SharedStorageError, match="same path"):
        _check_nodes(str(tmp_path))


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_cli_joins_a_running_cluster_and_resumes_a_step_there(
    ray_cluster: Any, smoke_run: tuple[Path, Any], tmp_path: Path
) -> None:
    """``--ray-address``: another process (the CLI) joins this test's cluster and runs the one step
    missing from a copy of the finished smoke run; it records what the local executor did."""
    import json
    import subprocess
    import sys

    from server.experiment.runner import Ledger

    address = ray_cluster.get_runtime_context().gcs_address
    out = tmp_path / "joined"
    shutil.copytree(smoke_run[0], out)
    missing = "hg_dagger/round_1/seed_0/evaluate"
    ledger_path = out / "ledger.json"
    ledger = json.loads(ledger_path.read_text())
    steps = ledger["steps"]
    local_result = steps.pop(missing)["result"]
    ledger_path.write_text(json.dumps(ledger))
    shutil.rmtree(out / "methods/hg_dagger/round_1/seed_0/evaluation")
    command = [sys.executable, "-m", "server.cli.main", "experiment", "--profile", "smoke"]
    command += ["--methods", ",".join(SMOKE_METHODS), "--out", str(out)]
    command += ["--executor", "ray", "--ray-address", address]
    done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=800)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert f"{missing} ... (ray task)" in done.stdout + done.stderr
    resumed = Ledger.open(ledger_path).steps
    assert _normalised(resumed[missing]["result"], out) == _normalised(local_result, smoke_run[0])


# ------------------------------------------------------------------ the wall-time model (no Ray)


def test_the_schedule_model_runs_independent_steps_side_by_side() -> None:
    from server.experiment.scaling_model import _Task, simulate

    tasks = [
        _Task("a", (), (10.0,), gpu=False),
        _Task("b", ("a",), (5.0, 5.0), gpu=False),  # two shares
        _Task("c", ("a",), (20.0,), gpu=True),
        _Task("d", ("c",), (1.0,), gpu=True),
    ]
    assert simulate(tasks, gpus=1, cpus=1) == 10 + 5 + 5 + 20 + 1
    assert simulate(tasks, gpus=1, cpus=3) == 10 + 20 + 1
    with pytest.raises(ValueError, match="GPU"):
        simulate(tasks, gpus=0, cpus=4)


def test_the_paper_estimate_shrinks_with_gpus_down_to_its_critical_path() -> None:
    from server.experiment.scaling_model import StageCosts, estimate_wall_s

    costs = StageCosts(demo_tick_s=0.01, collect_tick_s=0.02, eval_tick_s=0.02, cpu_train_step_s=0.5)
    paper = profile("paper", "lift")
    walls = [
        estimate_wall_s(paper, costs, gpus=n, cpus=8 * n, gpu_step_s=0.1, render_factor=1.0)[0]
        for n in (1, 2, 4, 8)
    ]
    assert walls == sorted(walls, reverse=True) and walls[0] > walls[1]
    serial = 50 * 300 * 0.01 + 50_000 * 0.1  # demos, then base training, before anything else
    assert walls[-1] > serial
