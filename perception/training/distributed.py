"""Data-parallel training under ``torchrun``: which process this is, and its process group.

``torchrun --nproc_per_node N -m flowgrasp train ...`` starts N copies of the command with
``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` in their environment; :func:`from_environment`
reads them (None for a plain, single-process run). The group's backend follows the device:
gloo on the CPU, NCCL on CUDA. Every rank reads the same stream of global batches and keeps
its own rows (``Ranks.rows``), so the ranks together train on exactly the objects, point
subsamples, augmentations and draws one process would.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["Ranks", "from_environment", "mean_over_ranks", "start", "stop"]


@dataclass(frozen=True)
class Ranks:
    """This process's place in a data-parallel run."""

    rank: int
    """0 to world - 1; rank 0 alone writes checkpoints and logs and validates."""
    world: int
    """Processes in the run."""
    local_rank: int
    """This process's index on its machine (its GPU on a CUDA run)."""

    def rows(self, batch_objects: int) -> slice:
        """The rows of a global batch of ``batch_objects`` that are this rank's."""
        share = batch_objects // self.world
        return slice(self.rank * share, (self.rank + 1) * share)


def from_environment(batch_objects: int) -> Ranks | None:
    """This process's ranks from torchrun's environment, or None when it was not started by
    a launcher (no ``WORLD_SIZE``). A ValueError, naming the values, when they are not
    integers or the global batch ``batch_objects`` does not split evenly over the ranks."""
    if "WORLD_SIZE" not in os.environ:
        return None
    names = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
    try:
        rank, world, local_rank = (int(os.environ.get(n, "0")) for n in names)
    except ValueError:
        got = {n: os.environ.get(n) for n in names}
        raise ValueError(f"the launcher's environment is not a set of integers: {got}") from None
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"RANK {rank} is not a rank of WORLD_SIZE {world}")
    if batch_objects % world:
        raise ValueError(
            f"batch_objects {batch_objects} (the global batch) does not split evenly over "
            f"WORLD_SIZE {world} processes; pass a multiple of {world}"
        )
    return Ranks(rank=rank, world=world, local_rank=local_rank)


def start(ranks: Ranks, device: torch.device) -> None:
    """Joins the run's process group (gloo on the CPU, NCCL on CUDA); the launcher's
    ``MASTER_ADDR`` and ``MASTER_PORT`` say where."""
    if device.type == "cuda":
        torch.cuda.set_device(device)
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend, rank=ranks.rank, world_size=ranks.world)


def stop(*, wait: bool = True) -> None:
    """Leaves the process group; ``wait``: first waits for every rank (rank 0 writes the
    last checkpoint while the others are done). A rank that fails leaves without waiting:
    the launcher then stops the others."""
    if dist.is_initialized():
        if wait:
            dist.barrier()
        dist.destroy_process_group()


def mean_over_ranks(values: dict[str, float], device: torch.device) -> dict[str, float]:
    """Each logged value (a mean over this rank's rows) averaged over the ranks: the mean
    over the global batch, as one process logs it (the ranks hold equal shares)."""
    packed = torch.tensor(list(values.values()), dtype=torch.float64, device=device)
    dist.all_reduce(packed)
    packed /= dist.get_world_size()
    return dict(zip(values, packed.tolist()))
