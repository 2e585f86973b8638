"""Where the networks run: the ``--device`` option of train, estimate, eval-pose and bench,
declared once, and the one place a name becomes a ``torch.device``.

Light on purpose (torch is imported only when a name is resolved), so that the commands'
options can hold it without loading model code. The CPU is the default: the shipped model
is the CPU recipe's output and every figure the README quotes was measured there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, get_args

if TYPE_CHECKING:
    import torch

__all__ = ["DeviceName", "DeviceOptions", "resolve_device"]

DeviceName = Literal["cpu", "cuda", "auto"]
"""'cpu', 'cuda' (a CUDA GPU, an error where there is none) or 'auto' (CUDA where torch
sees a GPU, else the CPU)."""


@dataclass(frozen=True)
class DeviceOptions:
    """Where the networks run."""

    device: DeviceName = "cpu"
    """Where the networks run: 'cpu' (the default: the results the README quotes), 'cuda' (a
    CUDA GPU; an error where there is none) or 'auto' (CUDA where there is a GPU, else the
    CPU). Random draws come from CPU generators whatever the device, so a CUDA run draws the
    same numbers; its float results differ from the CPU's in the last digits."""


def resolve_device(name: str, *, local_rank: int | None = None) -> torch.device:
    """The torch device of ``name`` (:data:`DeviceName`); ``local_rank``: this process's GPU
    on a machine that runs several (a data-parallel run's ``LOCAL_RANK``).

    A ValueError for an unknown name or 'cuda' where torch sees no GPU (or fewer than
    ``local_rank + 1``), naming the option and what to pass instead.
    """
    if name not in get_args(DeviceName):
        raise ValueError(f"unknown device {name!r}; expected one of {get_args(DeviceName)}")
    import torch  # here: the options hold this module without loading torch

    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        build = f"torch {torch.__version__}" + ("" if torch.version.cuda else ", a CPU-only build")
        raise ValueError(
            f"--device cuda: this machine has no CUDA GPU that torch can use ({build}); "
            "pass --device cpu, or --device auto to use a GPU only where there is one"
        )
    index = local_rank or 0
    if index >= torch.cuda.device_count():
        raise ValueError(
            f"--device {name}: process LOCAL_RANK {index} needs GPU {index}, but this machine "
            f"has {torch.cuda.device_count()}; start at most that many processes per machine"
        )
    return torch.device("cuda", index)
