"""Joint fit of the simulated people's approach and takeover against the paper's alpha on Lift.

``operator_calibration.py`` bisects on one trait (the preferred deflection) and finds alpha flat
in it; ``operator_levers.py`` changes one trait at a time and finds the similarity S of the
person's command with the policy's action, in z above all, is what holds alpha down. This bench
searches a grid over the traits that move S jointly: the approach funnel radius (descend while
still lining up, ``IntentParams.approach_funnel_m``), the waypoint tolerance and the divergence
threshold of the decision to take over, for one group, and reports for every grid point the
alpha reached during BlenDAgger interventions, with C, S and M and S per DoF group, and the grid
point nearest the paper's alpha, with responsiveness under BlenDAgger and HG-DAgger there.

It reads behaviour only (alpha, C, S, M, responsiveness): no success, discontinuity or distance
is read or printed, so the fit cannot be tuned to outcomes. It changes no preset.

    .venv/bin/python bench/operator_joint_fit.py --work var/operator-calibration-3000 \\
        --group expert [--episodes 4] [--funnel 0,0.05,0.1] [--tolerance 0.012] \\
        [--threshold 0.3,0.45,0.6] [--out report.md]
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from operator_calibration import PAPER_ALPHA, PAPER_RESPONSIVENESS_S, base_policy, probe  # noqa: E402

from robot_adapters.operator_model import GROUP_SPECS, GroupSpec  # noqa: E402
from robot_adapters.operator_model.population import Spread, with_means  # noqa: E402

GROUP_NAMES = ("xy", "z", "rot")


def floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def spread_of(mean: float) -> Spread:
    """A new trait's spread over people: SD a quarter of the mean, within half to 1.5 times it."""
    return Spread(mean, 0.25 * mean, 0.5 * mean, 1.5 * mean)


def variant(
    spec: GroupSpec, funnel_m: float, lookahead_s: float, tolerance_m: float, threshold: float
) -> GroupSpec:
    """The group with these four means (the old traits' SDs kept)."""
    moved = with_means(spec, waypoint_tolerance_m=tolerance_m, divergence_threshold=threshold)
    return replace(moved, approach_funnel_m=spread_of(funnel_m), yaw_lookahead_s=spread_of(lookahead_s))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=ROOT / "var" / "operator-calibration")
    parser.add_argument("--group", choices=sorted(PAPER_ALPHA), default="expert")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=800)
    parser.add_argument("--episodes", type=int, default=4, help="people (one episode each) per grid point")
    parser.add_argument("--max-ticks", type=int, default=450)
    parser.add_argument("--funnel", type=floats, default=[0.0, 0.05, 0.10], help="funnel radii [m]")
    parser.add_argument("--lookahead", type=floats, default=[0.0], help="grasp-yaw look-aheads [s]")
    parser.add_argument("--tolerance", type=floats, default=None, help="waypoint tolerances [m]")
    parser.add_argument("--threshold", type=floats, default=None, help="divergence thresholds")
    parser.add_argument("--out", type=Path, default=None, help="also write the table here (markdown)")
    args = parser.parse_args()
    spec = GROUP_SPECS[args.group]
    tolerances = args.tolerance or [spec.waypoint_tolerance_m.mean]
    thresholds = args.threshold or [spec.divergence_threshold.mean]
    target, target_sd = PAPER_ALPHA[args.group]
    checkpoint = base_policy(args.work, args.demos, args.train_steps)
    rows = []
    started = time.monotonic()
    grid = itertools.product(args.funnel, args.lookahead, tolerances, thresholds)
    for funnel_m, lookahead_s, tolerance_m, threshold in grid:
        t0 = time.monotonic()
        point = (funnel_m, lookahead_s, tolerance_m, threshold)
        fit, diag = probe(checkpoint, variant(spec, *point), "blendagger", args.episodes, args.max_ticks)
        n, mean, sd = fit.alpha_by_mode.get("blendagger", (0, math.nan, math.nan))
        responsiveness = fit.responsiveness_s_by_mode.get("blendagger", math.nan)
        rows.append((point, n, mean, sd, responsiveness, diag))
        print(
            f"funnel {funnel_m:.3f} look-ahead {lookahead_s:.2f} tol {tolerance_m:.3f} thr {threshold:.2f}: "
            f"alpha {mean:.3f} +/- {sd:.3f} "
            f"({n} ticks, {time.monotonic() - t0:.0f} s); {diag}",
            flush=True,
        )
    finite = [r for r in rows if math.isfinite(r[2])]
    if not finite:
        print("no BlenDAgger interventions at any grid point", file=sys.stderr)
        return 1
    best = min(finite, key=lambda r: abs(r[2] - target))
    gated, _ = probe(checkpoint, variant(spec, *best[0]), "hg_dagger", args.episodes, args.max_ticks)
    lines = [
        f"Group `{args.group}`, {args.episodes} people x 1 episode of <= {args.max_ticks} ticks per point, "
        f"base policy `{args.work / 'base'}`; {time.monotonic() - started:.0f} s in all.",
        "",
        "| funnel [m] | yaw look-ahead [s] | tolerance [m] | divergence threshold | "
        "alpha during interventions (ticks) | C median | S mean | S xy / z / rot | alpha xy / z / rot | "
        "M mean |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for (funnel_m, lookahead_s, tolerance_m, threshold), n, mean, sd, _, diag in rows:
        per_s = " / ".join(f"{diag.get(f'group{g}_similarity_mean', math.nan):.2f}" for g in range(3))
        per_a = " / ".join(f"{diag.get(f'group{g}_alpha_mean', math.nan):.2f}" for g in range(3))
        lines.append(
            f"| {funnel_m:.3f} | {lookahead_s:.2f} | {tolerance_m:.3f} | {threshold:.2f} | "
            f"{mean:.2f} +/- {sd:.2f} ({n}) | "
            f"{diag['confidence_median']:.2f} | {diag['similarity_mean']:.2f} | {per_s} | {per_a} | "
            f"{diag['magnitude_mean']:.2f} |"
        )
    (funnel_m, lookahead_s, tolerance_m, threshold), n, mean, sd, responsiveness, _ = best
    _, hg_mean, _ = gated.alpha_by_mode.get("hg_dagger", (0, math.nan, math.nan))
    lines += [
        "",
        f"Nearest the paper's {target:.2f} +/- {target_sd:.2f}: funnel {funnel_m:.3f} m, yaw look-ahead "
        f"{lookahead_s:.2f} s, tolerance "
        f"{tolerance_m:.3f} m, threshold {threshold:.2f}: alpha {mean:.2f} +/- {sd:.2f} ({n} ticks); "
        f"responsiveness {responsiveness:.2f} s BlenDAgger, "
        f"{gated.responsiveness_s_by_mode.get('hg_dagger', math.nan):.2f} s HG-DAgger (paper "
        f"{PAPER_RESPONSIVENESS_S['blendagger']:.2f} / {PAPER_RESPONSIVENESS_S['hg_dagger']:.2f} s); "
        f"alpha under HG-DAgger there {hg_mean:.2f}.",
    ]
    text = "\n".join(lines)
    print("\n" + text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
