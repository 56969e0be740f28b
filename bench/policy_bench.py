"""Policy-worker figures on this machine: chunk latency, kNN confidence latency, training speed.

Run: ``.venv/bin/python bench/policy_bench.py`` (``--quick`` for a short run, ``--help``).
Prints (1) chunk inference p50/p99 (batch 1, 16 DDIM steps, CPU) for ``cpu-small`` and
``paper-real`` (random weights: latency does not depend on them), (2) confidence-query p50/p99
at 1e4, 1e5, 1e6 embeddings of dimension 512, exact (faiss IndexFlatL2) and approximate (HNSW,
faiss IndexHNSWFlat), with recall@10 of the approximate index, (3) training samples per second.

Embeddings for (2) are synthetic trajectories (random walks in a 16-D latent space mapped
linearly to 512-D plus noise), like encoder features of consecutive observations; queries are
perturbed database points.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from policy_worker.config import KnnConfig, preset
from policy_worker.knn import Calibration, KnnUncertainty, measure_recall


def _percentiles(samples_ms: list[float]) -> str:
    a = np.asarray(samples_ms)
    return f"p50 {np.percentile(a, 50):8.2f} ms  p99 {np.percentile(a, 99):8.2f} ms  (n={len(a)})"


def _policy(preset_name: str, shapes: dict[str, tuple[int, ...]]):  # type: ignore[no-untyped-def]
    import torch

    from policy_worker.checkpoint import LoadedCheckpoint
    from policy_worker.dataset import resolve_layout
    from policy_worker.local_policy import LocalDiffusionPolicy
    from policy_worker.model import DiffusionPolicyModel
    from policy_worker.normalization import Normalization, RangeNormalizer

    model_config = preset(preset_name).model
    layout = resolve_layout(shapes, model_config)
    norm = Normalization(
        RangeNormalizer(np.zeros(layout.low_dim), np.ones(layout.low_dim)),
        RangeNormalizer(np.zeros(7), np.ones(7)),
    )
    torch.manual_seed(0)
    model = DiffusionPolicyModel(layout, model_config, norm).eval()
    dim = model.encoder.out_features
    data = np.random.default_rng(0).normal(size=(1000, dim)).astype(np.float32)
    knn = KnnUncertainty.build(data, np.arange(1000) // 100, KnnConfig())
    n_params = sum(p.numel() for p in model.parameters())
    checkpoint = LoadedCheckpoint(Path("."), model, knn, layout, model_config, norm, preset_name, "bench", {})
    return LocalDiffusionPolicy(checkpoint), n_params


def bench_inference(runs_small: int, runs_real: int) -> None:
    print("== chunk inference, batch 1, 16 DDIM steps, CPU ==")
    low: dict[str, tuple[int, ...]] = {
        "robot0_eef_pos": (3,),
        "robot0_eef_quat": (4,),
        "robot0_gripper_qpos": (2,),
        "robot0_joint_pos": (7,),
        "object-state": (10,),
    }
    real: dict[str, tuple[int, ...]] = {
        "proprio": (14,),
        "external_image": (128, 128, 3),
        "wrist_image": (128, 128, 3),
    }
    rng = np.random.default_rng(0)
    for name, shapes, runs in (("cpu-small", low, runs_small), ("paper-real", real, runs_real)):
        policy, n_params = _policy(name, shapes)
        t_o = policy.spec.obs_history
        obs = {
            k: (
                rng.integers(0, 255, (t_o, *s), dtype=np.uint8) if len(s) == 3 else rng.normal(size=(t_o, *s))
            )
            for k, s in shapes.items()
        }
        policy.infer_stacked(obs)  # warm-up
        totals, cpu, denoise = [], [], []
        for _ in range(runs):
            t0, c0 = time.perf_counter(), time.thread_time()
            chunk = policy.infer_stacked(obs)
            totals.append((time.perf_counter() - t0) * 1000)
            cpu.append((time.thread_time() - c0) * 1000)
            denoise.append(chunk.timings_ms["denoise_ms"])
        print(f"{name:10s} ({n_params / 1e6:6.2f} M params, T_o={t_o}) wall {_percentiles(totals)}")
        print(f"{'':10s}   CPU time of the thread {_percentiles(cpu)}  (= wall on an idle core)")
        print(f"{'':10s}   U-Net denoising wall p50 {np.percentile(denoise, 50):8.2f} ms")


def _trajectories(n: int, dim: int, rng: np.random.Generator) -> npt.NDArray[Any]:
    latent = 16
    steps = rng.normal(0, 0.05, (n, latent)).astype(np.float32)
    starts = np.repeat(rng.normal(0, 1, (n // 200 + 1, latent)), 200, axis=0)[:n].astype(np.float32)
    walk = starts + np.cumsum(steps.reshape(-1, 200, latent)[:, :, :], axis=1).reshape(-1, latent)[:n]
    mix = rng.normal(0, 1 / np.sqrt(latent), (latent, dim)).astype(np.float32)
    out: npt.NDArray[Any] = (walk @ mix + rng.normal(0, 0.01, (n, dim))).astype(np.float32)
    return out


def bench_knn(sizes: list[int], queries: int, exact_queries_1e6: int) -> None:
    import faiss

    from policy_worker.knn import hnsw_index

    faiss.omp_set_num_threads(1)  # one core per query, so CPU time is comparable
    print("== confidence query (10th-NN distance), dim 512, one query at a time, 1 thread ==")
    rng = np.random.default_rng(0)
    cfg = KnnConfig()
    for n in sizes:
        data = _trajectories(n, 512, rng)
        calibration = Calibration(10, 0.0, 1.0, "exact", n, 512, None)
        t0 = time.perf_counter()
        exact = KnnUncertainty(data, calibration)
        build_exact = time.perf_counter() - t0
        picks = rng.choice(n, size=queries, replace=False)
        q = data[picks] + rng.normal(0, 0.01, (queries, 512)).astype(np.float32)
        n_exact = exact_queries_1e6 if n >= 1_000_000 else queries
        times, cpu = [], []
        for i in range(n_exact):
            t0, c0 = time.perf_counter(), time.thread_time()
            exact.uncertainty(q[i : i + 1])
            times.append((time.perf_counter() - t0) * 1000)
            cpu.append((time.thread_time() - c0) * 1000)
        print(f"n={n:>8d} exact  (build {build_exact:6.1f} s) wall {_percentiles(times)}")
        print(f"{'':10s} exact CPU time {_percentiles(cpu)}")
        m, ef_c = cfg.hnsw_m, cfg.hnsw_ef_construction  # the product defaults
        t0 = time.perf_counter()
        index = hnsw_index(data, m, ef_c)
        build_hnsw = time.perf_counter() - t0
        flat = faiss.IndexFlatL2(512)
        flat.add(data)
        for ef in sorted({64, cfg.hnsw_ef_search, 2 * cfg.hnsw_ef_search}):
            index.hnsw.efSearch = ef
            approx = KnnUncertainty(data, Calibration(10, 0.0, 1.0, "hnsw", n, 512, None), index)
            times, cpu = [], []
            for i in range(queries):
                t0, c0 = time.perf_counter(), time.thread_time()
                approx.uncertainty(q[i : i + 1])
                times.append((time.perf_counter() - t0) * 1000)
                cpu.append((time.thread_time() - c0) * 1000)
            recall = measure_recall(index, flat, data, 10, min(200, n_exact), rng)
            picked = q[: min(200, n_exact)]
            rel = approx.kth_distance(picked) / np.maximum(exact.kth_distance(picked), 1e-12) - 1.0
            bad = float(np.mean(rel > 0.05))
            print(
                f"n={n:>8d} hnsw   (build {build_hnsw:6.1f} s, M={m}, ef_c={ef_c}, ef={ef}) "
                f"wall {_percentiles(times)}  recall@10 {recall:.3f}  "
                f"10th-NN distance error p50 {np.percentile(rel, 50):.1%}, >5 % off for {bad:.1%} of queries"
            )
            print(f"{'':10s} hnsw CPU time {_percentiles(cpu)}")
        del data, exact, approx, index, flat


def bench_training(steps: int) -> None:
    from policy_worker.training import base_config, run_training
    from tests.policy_worker.synthetic import write_demos

    print("== training throughput (cpu-small, 20 demos x 50 ticks, batch 64, 1 torch thread) ==")
    with tempfile.TemporaryDirectory() as tmp:
        demos = write_demos(Path(tmp) / "demos", 20)
        config = base_config("cpu-small", (demos,), Path(tmp) / "ckpt", num_steps=steps, progress=False)
        config = type(config)(**{**config.__dict__, "torch_threads": 1})
        t0 = time.perf_counter()
        result = run_training(config)
        elapsed = time.perf_counter() - t0
        from policy_worker.checkpoint import read_checkpoint_config

        info = read_checkpoint_config(result.checkpoint)["info"]
        print(
            f"cpu-small: {info['samples_per_s']:.0f} samples/s in the loop ({steps} steps); "
            f"{elapsed:.1f} s total incl. kNN index and checkpoint"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer runs, sizes 1e4 and 1e5 only")
    parser.add_argument("--skip-knn", action="store_true")
    parser.add_argument("--skip-inference", action="store_true")
    parser.add_argument("--skip-training", action="store_true")
    parser.add_argument("--sizes", type=int, nargs="*", default=None, help="kNN index sizes")
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s)")
    if not args.skip_inference:
        bench_inference(20 if args.quick else 100, 3 if args.quick else 10)
    if not args.skip_knn:
        sizes = [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000]
        sizes = args.sizes or sizes
        bench_knn(sizes, 200 if args.quick else 1000, 50)
    if not args.skip_training:
        bench_training(50 if args.quick else 300)


if __name__ == "__main__":
    main()
