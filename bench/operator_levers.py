"""Which behaviour of the simulated people moves alpha during BlenDAgger interventions on Lift?

``operator_calibration.py`` bisects on the preferred deflection and finds alpha nearly flat in it
(the similarity S of the person's command with the policy's action is what holds alpha down).
This bench changes one behaviour trait at a time from the expert group's presets and prints the
alpha reached, with what drove it (C, S, M of the controlled groups), so a calibration can choose
which trait to fit. It reads behaviour only: no success, discontinuity or distance is read or
printed. It changes no preset.

    .venv/bin/python bench/operator_levers.py --work var/operator-calibration-3000 [--episodes 4]

``--work`` is a folder with ``demos/`` and a trained ``base/`` checkpoint (e.g. the ``cpu``
profile's base policy linked in), as ``operator_calibration.py`` caches them.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from operator_calibration import base_policy, probe  # noqa: E402

from robot_adapters.operator_model import GROUP_SPECS, GroupSpec  # noqa: E402
from robot_adapters.operator_model.population import with_means  # noqa: E402


def variants(expert: GroupSpec) -> dict[str, GroupSpec]:
    """One trait changed at a time; the decision rule itself is the same under every method."""
    return {
        "expert presets": expert,
        "hands stay on 1.5 s after reaching (release_hold_s 0.3 -> 1.5)": replace(
            expert, decision=replace(expert.decision, release_hold_s=1.5)
        ),
        "longer interventions (min_intervention_s 0.8 -> 3.0)": replace(
            expert, decision=replace(expert.decision, min_intervention_s=3.0)
        ),
        "earlier takeover (divergence threshold 0.45 -> 0.25)": with_means(expert, divergence_threshold=0.25),
        "coarse alignment (waypoint tolerance 12 mm -> 40 mm)": with_means(expert, waypoint_tolerance_m=0.04),
        "the demos' plan (no approach offset, hover 0.10 m, gain 10/m, as LiftExpert)": replace(
            with_means(expert, gain_per_m=10.0, hover_m=0.10),
            approach_offset_m=replace(expert.approach_offset_m, mean=0.0, sd=0.0),
            hover_m=replace(with_means(expert, hover_m=0.10).hover_m, sd=0.0),
            gain_per_m=replace(with_means(expert, gain_per_m=10.0).gain_per_m, sd=0.0),
        ),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, default=ROOT / "var" / "operator-calibration")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--train-steps", type=int, default=800)
    parser.add_argument("--episodes", type=int, default=4, help="people (one episode each) per variant")
    parser.add_argument("--max-ticks", type=int, default=450)
    parser.add_argument("--only", default="", help="run the variants whose label contains this")
    args = parser.parse_args()
    checkpoint = base_policy(args.work, args.demos, args.train_steps)
    rows = []
    chosen = {k: v for k, v in variants(GROUP_SPECS["expert"]).items() if args.only in k}
    for label, spec in chosen.items():
        started = time.monotonic()
        fit, diag = probe(checkpoint, spec, "blendagger", args.episodes, args.max_ticks)
        n, mean, sd = fit.alpha_by_mode.get("blendagger", (0, float("nan"), float("nan")))
        rows.append((label, n, mean, sd, diag))
        took = time.monotonic() - started
        print(f"{label}: alpha {mean:.3f} +/- {sd:.3f} ({n} ticks, {took:.0f} s); {diag}", flush=True)
    print("\n| variant (expert group) | alpha during interventions | ticks | C median | S mean | M mean |")
    print("| --- | --- | --- | --- | --- | --- |")
    for label, n, mean, sd, diag in rows:
        print(
            f"| {label} | {mean:.2f} +/- {sd:.2f} | {n} | {diag['confidence_median']:.2f} | "
            f"{diag['similarity_mean']:.2f} | {diag['magnitude_mean']:.2f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
