"""Calibrate the operator population to the paper's *behaviour* statistics on MuJoCo Lift.

Never outcomes: the only targets are the paper's mean alpha during BlenDAgger interventions
(0.50 experts, 0.57 novices; SD 0.32 / 0.33 reported beside) and responsiveness (0.20 s
BlenDAgger, 0.15 s HG-DAgger, reported beside). Success, discontinuity and distance are
neither read nor printed.

Steps (cached under ``--work``): scripted Lift demos -> a small ``cpu-small`` base policy ->
for each group, a bisection on the group's mean preferred deflection, each probe running
``--episodes`` BlenDAgger collection episodes through the server's own station (one simulated
person per episode) and reading alpha with ``server.analysis.operator_fit`` -> HG-DAgger
episodes at the fitted value for responsiveness -> ``operator-fit`` on synthetic people of
known parameters (the fake robot) -> ``docs/results/operator-calibration.md``.

    .venv/bin/python bench/operator_calibration.py [--work var/operator-calibration] [--episodes 4]
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robot_adapters.operator_model import (  # noqa: E402
    GROUP_SPECS,
    GroupSpec,
    IntentParams,
    MotorParams,
    PersonParams,
    SimulatedPerson,
    make_intent,
    sample_person,
    with_means,
)
from server.analysis.operator_fit import OperatorFit, fit_folder  # noqa: E402
from server.core.episode_metadata import PARTICIPANT  # noqa: E402

PAPER_ALPHA = {"expert": (0.50, 0.32), "novice": (0.57, 0.33)}
PAPER_RESPONSIVENESS_S = {"blendagger": 0.20, "hg_dagger": 0.15}


def base_policy(work: Path, n_demos: int, steps: int) -> Path:
    from policy_worker.training import base_config, train_policy
    from robot_adapters.demos import record_demos

    demos = work / "demos"
    if not any(demos.glob("*.episode")):
        record_demos("lift", n_demos, demos)
    checkpoint = work / "base"
    if not (checkpoint / "weights.pt").exists():
        config = base_config(
            "cpu-small", (demos,), checkpoint, num_steps=steps, progress=False, torch_threads=1
        )
        train_policy(config)
    return checkpoint


def run_people(checkpoint: Path, mode: str, people: list[PersonParams], out: Path, max_ticks: int) -> None:
    """One Lift collection episode per person under ``mode``, through the server's station."""
    import numpy as np

    from server.core.episode_format import EpisodeSource
    from server.experiment.evaluate import run_sim_episode
    from server.experiment.sim_station import SimClock, make_station
    from server.station.operator_session import ClientInfo

    clock = SimClock()
    station = make_station("lift", checkpoint, mode, "blended", out, 0, clock)
    seq = 0
    try:
        station.sessions.connect(ClientInfo(client_id="bench", label="bench", role="operator"))
        station.sessions.claim("bench")
        rate = station.config.loop.control_rate_hz
        for index, person in enumerate(people):
            operator = SimulatedPerson(make_intent(station.adapter, person.intent, rate), person, rate, index)
            operator.seq = seq

            def before_tick(last_tick: Any, operator: SimulatedPerson = operator, index: int = index) -> None:
                if last_tick is None:
                    operator.reset(index)
                executed = np.zeros(7) if last_tick is None else last_tick.executed_action
                station.submit_operator_input("bench", operator.step(executed))

            run_sim_episode(
                station, clock, f"{person.participant_id}-{mode}", "lift", 100_000 + index,
                EpisodeSource.COLLECTION, {PARTICIPANT: person.participant_id}, max_ticks, before_tick,
            )  # fmt: skip
            seq = operator.seq
        station.sync_recorder()
    finally:
        station.close()


def diagnostics(out: Path) -> dict[str, float]:
    """What drove alpha at the BlenDAgger intervention ticks: C, S and M of the controlled groups."""
    import numpy as np

    from server.core.episode_reader import iter_episodes

    conf, sim, mag = [], [], []
    groups: dict[int, dict[str, list[float]]] = {}
    for episode in iter_episodes(out, images=False):
        flags = np.asarray(episode.columns["intervening"], dtype=bool)  # (T, G)
        on = flags.any(axis=1)
        similarity = np.asarray(episode.columns["similarity"])
        alpha = np.asarray(episode.columns["alpha"])
        conf.extend(np.asarray(episode.columns["confidence"])[on].tolist())
        sim.extend(similarity[flags].tolist())
        mag.extend(np.asarray(episode.columns["magnitude"])[flags].tolist())
        for g in range(flags.shape[1]):
            part = groups.setdefault(g, {"similarity": [], "alpha": []})
            part["similarity"].extend(similarity[flags[:, g], g].tolist())
            part["alpha"].extend(alpha[flags[:, g], g].tolist())
    nan = float("nan")
    result = {
        "confidence_median": float(np.median(conf)) if conf else nan,
        "confidence_p90": float(np.percentile(conf, 90)) if conf else nan,
        "similarity_mean": float(np.mean(sim)) if sim else nan,
        "magnitude_mean": float(np.mean(mag)) if mag else nan,
    }
    for g, part in sorted(groups.items()):  # per DoF group: share of the controlled ticks, S, alpha
        result[f"group{g}_ticks"] = float(len(part["alpha"]))
        result[f"group{g}_similarity_mean"] = float(np.mean(part["similarity"])) if part["alpha"] else nan
        result[f"group{g}_alpha_mean"] = float(np.mean(part["alpha"])) if part["alpha"] else nan
    return result


def probe(
    checkpoint: Path, spec: GroupSpec, mode: str, n: int, max_ticks: int
) -> tuple[OperatorFit, dict[str, float]]:
    out = Path(tempfile.mkdtemp(prefix=f"opcal-{spec.name}-{mode}-"))
    try:
        people = [sample_person(spec, i) for i in range(n)]
        run_people(checkpoint, mode, people, out, max_ticks)
        return fit_folder(out), diagnostics(out)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def calibrate(checkpoint: Path, group: str, n: int, iterations: int, max_ticks: int) -> dict[str, Any]:
    """Bisection on the mean preferred deflection: alpha falls as the push grows."""
    target, _ = PAPER_ALPHA[group]
    lo, hi = 0.05, 0.9
    spec = GROUP_SPECS[group]
    trace = []
    best: tuple[float, float, OperatorFit, dict[str, float]] | None = None  # |error|, deflection, fit, diag
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        fit, diag = probe(checkpoint, with_means(spec, preferred_deflection=mid), "blendagger", n, max_ticks)
        n_ticks, mean, sd = fit.alpha_by_mode.get("blendagger", (0, float("nan"), float("nan")))
        trace.append((mid, mean, sd, n_ticks, fit.deflection.mean if fit.deflection else float("nan")))
        print(
            f"{group}: preferred deflection {mid:.3f} -> alpha {mean:.3f} +/- {sd:.3f} ({n_ticks} ticks); "
            f"{diag}",
            flush=True,
        )
        if math.isfinite(mean) and (best is None or abs(mean - target) < best[0]):
            best = (abs(mean - target), mid, fit, diag)
        if not math.isfinite(mean) or mean < target:
            hi = mid  # too little sharing: push less
        else:
            lo = mid
    assert best is not None, f"no BlenDAgger interventions for the {group} group"
    fitted = with_means(spec, preferred_deflection=best[1])
    gated, _ = probe(checkpoint, fitted, "hg_dagger", n, max_ticks)
    return {
        "group": group,
        "deflection": best[1],
        "trace": trace,
        "blend": best[2],
        "diag": best[3],
        "gated": gated,
    }


def fake_probe(spec: GroupSpec, mode: str, n: int, confidence: float) -> OperatorFit:
    from robot_adapters.operator_model.synthetic import record_fake_episode

    out = Path(tempfile.mkdtemp(prefix=f"opcal-fake-{spec.name}-{mode}-"))
    try:
        for i in range(n):
            record_fake_episode(
                sample_person(spec, i), mode, i, out, n_ticks=300, confidence=confidence, wander=0.3
            )
        return fit_folder(out)
    finally:
        shutil.rmtree(out, ignore_errors=True)


def calibrate_fake(group: str, n: int, iterations: int, confidence: float) -> dict[str, Any]:
    """The same bisection on the fake robot, where the policy's confidence is a known constant."""
    target, _ = PAPER_ALPHA[group]
    lo, hi = 0.05, 0.9
    spec = GROUP_SPECS[group]
    best: tuple[float, float, OperatorFit] | None = None
    trace = []
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        fit = fake_probe(with_means(spec, preferred_deflection=mid), "blendagger", n, confidence)
        _, mean, sd = fit.alpha_by_mode.get("blendagger", (0, float("nan"), float("nan")))
        trace.append((mid, mean, sd))
        print(f"fake {group}: preferred deflection {mid:.3f} -> alpha {mean:.3f} +/- {sd:.3f}", flush=True)
        if math.isfinite(mean) and (best is None or abs(mean - target) < best[0]):
            best = (abs(mean - target), mid, fit)
        if not math.isfinite(mean) or mean < target:
            hi = mid
        else:
            lo = mid
    assert best is not None
    gated = fake_probe(with_means(spec, preferred_deflection=best[1]), "hg_dagger", n, confidence)
    return {"group": group, "deflection": best[1], "blend": best[2], "gated": gated, "trace": trace}


def fake_section(results: list[dict[str, Any]], n: int, confidence: float) -> str:
    lines = [
        "",
        "## The same fit where confidence is not the bottleneck (fake robot, C fixed)",
        "",
        "The fake reach robot (`robot_adapters/operator_model/synthetic.py`): the policy is the reach",
        f"controller plus a slow random disturbance, its confidence fixed at C = {confidence}; {n} people",
        "per probe, 300 ticks each, the same bisection on the mean preferred deflection. This shows what the",
        "operator model reaches when the policy's confidence does not force alpha to 0; it is not the",
        "paper's task.",
        "",
        "| group | fitted mean preferred deflection | alpha reached (mean +/- SD) | paper | "
        "responsiveness blend / HG [s] | paper [s] |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        n_ticks, mean, sd = r["blend"].alpha_by_mode.get("blendagger", (0, float("nan"), float("nan")))
        pm, ps = PAPER_ALPHA[r["group"]]
        rb = r["blend"].responsiveness_s_by_mode.get("blendagger", float("nan"))
        rg = r["gated"].responsiveness_s_by_mode.get("hg_dagger", float("nan"))
        lines.append(
            f"| {r['group']} | {r['deflection']:.3f} | {mean:.2f} +/- {sd:.2f} (n={n_ticks}) | "
            f"{pm:.2f} +/- {ps:.2f} | {rb:.2f} / {rg:.2f} | 0.20 / 0.15 |"
        )
    lines += ["", "Trace (preferred deflection -> alpha mean, SD):", ""]
    for r in results:
        lines += [f"- {r['group']}: {mid:.3f} -> {mean:.3f}, {sd:.3f}" for mid, mean, sd in r["trace"]]
    return "\n".join(lines) + "\n"


def recovery(n_episodes: int) -> list[tuple[str, float, float]]:
    """operator-fit on synthetic people of known parameters: (name, truth, estimate) rows."""
    from robot_adapters.operator_model.synthetic import record_fake_episode

    rows = []
    truths = [
        MotorParams(
            reaction_delay_s=0.233,
            lag_time_constant_s=0.10,
            preferred_deflection=0.45,
            noise_coefficient=0.10,
        ),
        MotorParams(
            reaction_delay_s=0.333,
            lag_time_constant_s=0.15,
            preferred_deflection=0.30,
            noise_coefficient=0.15,
            leakage=0.1,
        ),
    ]
    for k, motor in enumerate(truths):
        person = PersonParams(f"synthetic-{k}", "custom", IntentParams(gain_per_m=50.0), motor)
        out = Path(tempfile.mkdtemp(prefix="opfit-"))
        try:
            for mode in ("hg_dagger", "blendagger"):
                for seed in range(n_episodes):
                    record_fake_episode(person, mode, seed, out)
            fit = fit_folder(out)
        finally:
            shutil.rmtree(out, ignore_errors=True)
        rows += [
            (f"person {k}: reaction delay [s]", motor.reaction_delay_s, fit.reaction_delay_s or float("nan")),
            (
                f"person {k}: lag time constant [s]",
                motor.lag_time_constant_s,
                fit.lag_time_constant_s or float("nan"),
            ),
            (
                f"person {k}: noise coefficient",
                motor.noise_coefficient,
                fit.noise_coefficient or float("nan"),
            ),
            (
                f"person {k}: mean deflection",
                motor.preferred_deflection,
                fit.deflection.mean if fit.deflection else float("nan"),
            ),
        ]
    return rows


def report(
    results: list[dict[str, Any]],
    rows: list[tuple[str, float, float]],
    args: argparse.Namespace,
    wall_s: float,
) -> str:
    lines = [
        "# Operator model v2: calibration against behaviour",
        "",
        f"Written by `bench/operator_calibration.py` ({args.episodes} episodes per probe, {args.iterations} bisection",  # noqa: E501
        f"steps per group, base policy `cpu-small` trained {args.train_steps} steps on {args.demos} scripted Lift demos,",  # noqa: E501
        f"episodes of at most {args.max_ticks} ticks; {wall_s / 60:.1f} min on this machine's shared CPU).",
        "",
        "**Only behaviour is fitted**: mean alpha during BlenDAgger interventions. Responsiveness is",
        "reported beside the paper's. Task success, action discontinuity and state/trajectory distance are",
        "never read by the calibration, never used to choose a parameter, and not printed here.",
        "",
        "## Fitted population means (preferred deflection; every other trait as in `population.py`)",
        "",
        "| group | fitted mean preferred deflection | alpha reached (mean +/- SD) | paper | deflection |h| observed | responsiveness blend / HG [s] | paper [s] |",  # noqa: E501
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        n, mean, sd = r["blend"].alpha_by_mode.get("blendagger", (0, float("nan"), float("nan")))
        pm, ps = PAPER_ALPHA[r["group"]]
        d = r["blend"].deflection
        rb = r["blend"].responsiveness_s_by_mode.get("blendagger", float("nan"))
        rg = r["gated"].responsiveness_s_by_mode.get("hg_dagger", float("nan"))
        lines.append(
            f"| {r['group']} | {r['deflection']:.3f} | {mean:.2f} +/- {sd:.2f} (n={n} ticks) | {pm:.2f} +/- {ps:.2f} | "  # noqa: E501
            f"{d.mean if d else float('nan'):.2f} | {rb:.2f} / {rg:.2f} | 0.20 / 0.15 |"
        )
    lines += [
        "",
        "What drove alpha at the fitted value's BlenDAgger intervention ticks (alpha_tgt = f(S, M) f(C, M)):",
        "",
        "| group | confidence C median | C 90th pct | similarity S mean (controlled groups) "
        "| magnitude M mean |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in results:
        g = r["diag"]
        lines.append(
            f"| {r['group']} | {g['confidence_median']:.3f} | {g['confidence_p90']:.3f} | "
            f"{g['similarity_mean']:.3f} | {g['magnitude_mean']:.3f} |"
        )
    lines += ["", "Bisection trace (preferred deflection -> alpha mean, SD, ticks, observed |h|):", ""]
    for r in results:
        for mid, mean, sd, n, d in r["trace"]:
            lines.append(f"- {r['group']}: {mid:.3f} -> {mean:.3f}, {sd:.3f}, {n}, {d:.3f}")
    lines += [
        "",
        "## operator-fit recovers known parameters (synthetic people on the fake robot)",
        "",
        f"{args.recovery_episodes} HG-DAgger + {args.recovery_episodes} BlenDAgger episodes of 450 ticks per person",  # noqa: E501
        "(`robot_adapters/operator_model/synthetic.py`). Stated error (also asserted by",
        "`tests/robot_adapters/test_operator_model_fit.py`): delay within 0.1 s (3 ticks), lag and noise",
        "within 30%, mean deflection within 0.05.",
        "",
        "| parameter | truth | estimate | error |",
        "| --- | --- | --- | --- |",
    ]
    for name, truth, estimate in rows:
        lines.append(f"| {name} | {truth:.3f} | {estimate:.3f} | {estimate - truth:+.3f} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--work", type=Path, default=ROOT / "var" / "operator-calibration")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=800)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--max-ticks", type=int, default=240)
    parser.add_argument("--recovery-episodes", type=int, default=3)
    parser.add_argument("--groups", default="expert,novice")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "operator-calibration.md")
    parser.add_argument("--fake-only", action="store_true", help="only the fake-robot fit, appended to --out")
    parser.add_argument("--fake-confidence", type=float, default=0.9)
    parser.add_argument("--fake-people", type=int, default=4)
    parser.add_argument("--fake-iterations", type=int, default=6)
    args = parser.parse_args()
    start = time.monotonic()
    groups = args.groups.split(",")
    fake = [calibrate_fake(g, args.fake_people, args.fake_iterations, args.fake_confidence) for g in groups]
    fake_text = fake_section(fake, args.fake_people, args.fake_confidence)
    if args.fake_only:
        with args.out.open("a") as f:
            f.write(fake_text)
        print(fake_text)
        return 0
    args.work.mkdir(parents=True, exist_ok=True)
    checkpoint = base_policy(args.work, args.demos, args.train_steps)
    print(f"base policy ready ({time.monotonic() - start:.0f} s)", flush=True)
    results = [calibrate(checkpoint, g, args.episodes, args.iterations, args.max_ticks) for g in groups]
    rows = recovery(args.recovery_episodes)
    for name, truth, estimate in rows:
        print(f"{name}: truth {truth:.3f} estimate {estimate:.3f}")
    text = report(results, rows, args, time.monotonic() - start) + fake_text
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
