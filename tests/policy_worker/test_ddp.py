"""The training script under DistributedDataParallel: two gloo processes on the CPU."""

from __future__ import annotations

import hashlib
import os
import socket
from pathlib import Path

import torch
import torch.multiprocessing as mp

from policy_worker.config import ModelConfig, TrainConfig


def _rank_main(rank: int, port: int, data: str, out: str, hashes: str) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE="2", LOCAL_RANK=str(rank)
    )
    from policy_worker.training import run_training

    config = TrainConfig(
        data_dirs=(Path(data),),
        output_dir=Path(out),
        model=ModelConfig(down_dims=(16, 32), step_embed_dim=16),
        batch_size=16,
        num_steps=8,
        warmup_steps=2,
        progress=False,
        torch_threads=1,
    )
    result = run_training(config)
    digest = hashlib.sha256()
    for tensor in result.ema_model.state_dict().values():
        digest.update(tensor.detach().numpy().tobytes())
    Path(hashes, f"rank{rank}.txt").write_text(f"{result.world_size} {digest.hexdigest()} {result.losses[0]}")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def test_two_gloo_ranks_train_and_agree(tmp_path: Path, demo_dir: Path) -> None:
    mp.spawn(  # type: ignore[attr-defined, no-untyped-call]
        _rank_main, args=(_free_port(), str(demo_dir), str(tmp_path / "ckpt"), str(tmp_path)), nprocs=2
    )
    world0, hash0, loss0 = (tmp_path / "rank0.txt").read_text().split()
    world1, hash1, loss1 = (tmp_path / "rank1.txt").read_text().split()
    assert world0 == world1 == "2"
    assert hash0 == hash1  # gradients were all-reduced: identical weights on both ranks
    assert loss0 != loss1  # ... although each rank trained on its own batches
    assert (tmp_path / "ckpt" / "config.json").is_file()
    assert torch.load(tmp_path / "ckpt" / "train_state.pt", weights_only=True)["step"] == 8
