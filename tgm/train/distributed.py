"""Data-parallel training on ``torch.distributed`` (``train.devices`` processes, DistributedDataParallel).

The training stage launches its ranks itself (``launch``: one process per device, a rendezvous on 127.0.0.1,
NCCL on CUDA, gloo on the CPU) or runs under ``torchrun`` (``RANK`` / ``WORLD_SIZE`` in the environment). Every
rank draws the same global batch of ``train.batch_size`` samples and trains on its contiguous shard
(``tgm.train.data.shard``); gradients are averaged across ranks, so N ranks at global batch B follow the weights
of one process at batch B to floating-point tolerance. Rank 0 alone checkpoints, logs and writes the policy and
the manifest; every rank resumes from the same checkpoint. A rank that dies or raises stops the others and the
stage fails with ``RankFailed``.
"""

from __future__ import annotations

import datetime
import os
import socket

import torch
import torch.distributed as dist

# a collective waits this long for a rank (rank 0's in-training checks run while the others wait)
TIMEOUT = datetime.timedelta(hours=1)


class RankFailed(RuntimeError):
    """A data-parallel rank died or raised; the stage failed and the last checkpoint is kept."""


def world() -> tuple[int, int]:
    """(rank, world size) of this process: (0, 1) outside a process group."""
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def rank_device(device: torch.device, rank: int) -> torch.device:
    """The device of ``rank``: ``cuda:<local rank>`` on CUDA (of the devices CUDA_VISIBLE_DEVICES shows), else
    ``device``."""
    if device.type == "cuda":
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", rank)))
    return device


def init_from_env(device: torch.device) -> bool:
    """Join the process group torchrun describes (``RANK``, ``WORLD_SIZE``, ``MASTER_ADDR``/``PORT``); False when
    the environment describes none or a group exists already."""
    if dist.is_initialized() or int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return False
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=TIMEOUT)
    return True


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world_size: int, port: int, backend: str, fn, args: tuple, results) -> None:
    os.environ["LOCAL_RANK"] = str(rank)
    dist.init_process_group(backend, init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world_size,
                            timeout=TIMEOUT)
    try:
        out = fn(*args)
        if rank == 0:
            results.put(out)
    finally:
        dist.destroy_process_group()


def launch(world_size: int, device: torch.device, fn, args: tuple, what: str):
    """Run ``fn(*args)`` in ``world_size`` spawned ranks; rank 0's return value. ``what`` names the work in the
    error raised when a rank fails."""
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    results = ctx.SimpleQueue()
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda" and torch.cuda.device_count() < world_size:
        raise RankFailed(f"{what}: train.devices={world_size} but {torch.cuda.device_count()} CUDA devices are "
                         "visible (CUDA_VISIBLE_DEVICES)")
    try:
        mp.start_processes(_rank_main, args=(world_size, _free_port(), backend, fn, args, results),
                           nprocs=world_size, join=True, start_method="spawn")
    except mp.ProcessExitedException as e:
        how = f"was killed by signal {e.signal_name}" if e.signal_name else f"exited with code {e.exit_code}"
        raise RankFailed(f"{what}: rank {e.error_index} of {world_size} {how}; the other ranks were stopped and "
                         "the stage failed (rerun it to resume from the last checkpoint)") from None
    except mp.ProcessRaisedException as e:
        last = [ln for ln in str(e).strip().splitlines() if ln.strip()][-1]
        raise RankFailed(f"{what}: rank {e.error_index} of {world_size} failed: {last}; the other ranks were "
                         "stopped and the stage failed (rerun it to resume from the last checkpoint)") from None
    return results.get() if not results.empty() else None


def all_mean(t: torch.Tensor) -> torch.Tensor:
    """The mean of ``t`` over the ranks (``t`` itself with one rank)."""
    if world()[1] > 1:
        t = t.clone()
        dist.all_reduce(t)
        t /= world()[1]
    return t


def all_sum(t: torch.Tensor) -> torch.Tensor:
    if world()[1] > 1:
        t = t.clone()
        dist.all_reduce(t)
    return t
