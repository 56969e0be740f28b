"""``blendagger train`` and ``blendagger worker``; torch is imported only inside the handlers."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
from pathlib import Path
from typing import Any

from policy_worker.config import DR_SETTINGS, PRESETS


def register(sub: Any) -> None:
    train = sub.add_parser("train", help="train a diffusion policy, or fine-tune one with IWR (--base)")
    train.add_argument(
        "--data", type=Path, action="append", required=True, help="episode directory (repeatable)"
    )
    train.add_argument("--out", type=Path, required=True, help="checkpoint directory to write")
    train.add_argument("--preset", choices=sorted(PRESETS), default="cpu-small")
    train.add_argument("--base", type=Path, default=None, help="base checkpoint: fine-tune from it (IWR)")
    train.add_argument("--steps", type=int, default=None, help="gradient steps (default: preset's)")
    train.add_argument("--epochs", type=int, default=None, help="epochs over the samples (overrides --steps)")
    train.add_argument("--batch-size", type=int, default=None)
    train.add_argument("--lr", type=float, default=None)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument(
        "--iwr", action=argparse.BooleanOptionalAction, default=None, help="default: on with --base"
    )
    train.add_argument(
        "--dr-setting", choices=DR_SETTINGS, default="sim", help="sim: D_R = demos + autonomous"
    )
    train.add_argument("--resume", action="store_true", help="continue from <out>/train_state.pt")
    train.add_argument("--device", default="cpu")
    train.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(handler=_train)

    worker = sub.add_parser("worker", help="serve a policy checkpoint over websocket + msgpack")
    worker.add_argument("--checkpoint", type=Path, required=True)
    worker.add_argument("--host", default="127.0.0.1")
    worker.add_argument("--port", type=int, default=8765)
    worker.add_argument(
        "--api-key",
        default=os.environ.get("BLENDAGGER_WORKER_API_KEY"),
        help="default: $BLENDAGGER_WORKER_API_KEY",
    )
    worker.add_argument("--device", default="cpu")
    worker.add_argument("--threads", type=int, default=2, help="inference threads")
    worker.add_argument(
        "--nice",
        type=int,
        default=0,
        choices=range(20),
        metavar="0-19",
        help=(
            "lower this process's CPU priority by N: for a CPU worker sharing cores with the server "
            "(blendagger up passes 5), so that under contention the server's threads get the cores first"
        ),
    )
    worker.set_defaults(handler=_worker)


def _train(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from policy_worker.training import base_config, fine_tune, train_policy

    common: dict[str, Any] = {
        "resume": args.resume,
        "device": args.device,
        "torch_threads": args.threads,
        "progress": not args.no_progress,
        "dr_setting": args.dr_setting,
    }
    if args.batch_size is not None:
        common["batch_size"] = args.batch_size
    if args.base is not None:
        if args.lr is not None:
            common["lr"] = args.lr
        if args.iwr is not None:
            common["iwr"] = args.iwr
        dr = common.pop("dr_setting")
        out = fine_tune(
            args.base,
            tuple(args.data),
            args.out,
            num_steps=args.steps,
            epochs=args.epochs,
            dr_setting=dr,
            seed=args.seed,
            **common,
        )
    else:
        overrides = dict(common, seed=args.seed, iwr=bool(args.iwr))
        if args.steps is not None:
            overrides["num_steps"] = args.steps
        if args.epochs is not None:
            overrides["epochs"] = args.epochs
        if args.lr is not None:
            overrides["lr"] = args.lr
        out = train_policy(base_config(args.preset, tuple(args.data), args.out, **overrides))
    print(f"checkpoint: {out}")
    return 0


def _worker(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    import asyncio

    from policy_worker.worker import PolicyWorker, WorkerConfig

    if args.nice:
        os.nice(args.nice)
    config = WorkerConfig(args.checkpoint, args.host, args.port, args.api_key, args.device, args.threads)
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(PolicyWorker(config).serve_forever())
    return 0
