"""Multi-process training through ``torchrun`` and ``torch.distributed`` DDP.

``torchrun --nproc-per-node N -m maple.cli train ...`` sets ``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; :func:`init_distributed` then joins the
process group (gloo on the CPU, NCCL on GPUs, one GPU per process chosen by ``LOCAL_RANK``).
Without those variables it is a single process and no process group. Gradient averaging is
DDP's; this module only wraps, reduces logged values and splits batches.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, overload

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.parallel import DistributedDataParallel

from maple.errors import MapleInputError

TORCHRUN_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR")
DevicePref = Literal["auto", "cpu", "cuda"]


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the run."""

    rank: int = 0
    """Global rank (0 .. world_size - 1)."""
    world_size: int = 1
    """Number of processes."""
    local_rank: int = 0
    """Rank on this machine (selects the GPU)."""
    device: torch.device = torch.device("cpu")
    """Device this process computes on."""
    backend: str | None = None
    """Process-group backend (``gloo`` / ``nccl``); None without a process group."""
    owns_group: bool = False
    """Whether :func:`init_distributed` created the process group (:func:`shutdown` ends it)."""

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that writes checkpoints and metrics."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        """Whether collectives run (a process group of more than one process)."""
        return self.world_size > 1 and dist.is_available() and dist.is_initialized()


def _select_device(pref: str, local_rank: int) -> torch.device:
    if pref not in ("auto", "cpu", "cuda"):
        raise MapleInputError(
            f"must be one of 'auto', 'cpu', 'cuda', got {pref!r}", source="device"
        )
    if pref == "cpu" or (pref == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise MapleInputError(
            "'cuda' was asked for, but no CUDA device is available", source="device"
        )
    count = torch.cuda.device_count()
    if local_rank >= count:
        raise MapleInputError(
            f"LOCAL_RANK {local_rank} needs GPU {local_rank}, but only {count} are visible",
            source="environment",
            field="LOCAL_RANK",
        )
    torch.cuda.set_device(local_rank)
    return torch.device("cuda", local_rank)


def _env_int(name: str) -> int:
    value = os.environ[name]
    try:
        return int(value)
    except ValueError:
        raise MapleInputError(
            f"expected an integer, got {value!r}", source="environment", field=name
        ) from None


def launched_by_torchrun() -> bool:
    """Whether the torchrun environment variables are set."""
    return all(k in os.environ for k in TORCHRUN_ENV)


def init_distributed(device_pref: DevicePref | str = "auto") -> DistInfo:
    """Join the torchrun process group if launched by torchrun, else a single process."""
    if not launched_by_torchrun():
        return DistInfo(device=_select_device(device_pref, 0))
    rank, world_size, local_rank = (_env_int(k) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    if not 0 <= rank < world_size:
        raise MapleInputError(
            f"RANK {rank} is outside 0..{world_size - 1}", source="environment", field="RANK"
        )
    device = _select_device(device_pref, local_rank)
    backend = "nccl" if device.type == "cuda" else "gloo"
    owns = False
    if not dist.is_initialized():
        dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world_size)
        owns = True
    else:
        backend = dist.get_backend()
    return DistInfo(rank, world_size, local_rank, device, backend, owns)


class TrainStep(nn.Module):
    """The module a training loop runs its step through (and DDP wraps): DDP synchronises
    gradients only for computations that go through the wrapped module's ``forward``, and a
    MAPLE stage's step (a whole rollout, its losses) is not a forward of the model.

    ``step(StageCall(fn), *args, **kwargs)`` returns ``fn(model, *args, **kwargs)``; any other
    call is the wrapped model's own forward (a plain model's step calls ``step(x)``). The model
    is the submodule ``model``: :func:`unwrap` returns it."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, fn_or_input: Any, *args: Any, **kwargs: Any) -> Any:
        if isinstance(fn_or_input, StageCall):
            return fn_or_input.fn(self.model, *args, **kwargs)
        return self.model(fn_or_input, *args, **kwargs)


@dataclass(frozen=True)
class StageCall:
    """A stage computation ``fn(model, ...)`` passed through :class:`TrainStep`'s forward."""

    fn: Callable[..., Any]


def wrap_ddp(model: nn.Module, info: DistInfo, find_unused_parameters: bool = False) -> nn.Module:
    """``model`` in DistributedDataParallel when more than one process runs, else itself.
    The model must already be on ``info.device``; DDP broadcasts rank 0's parameters."""
    if not info.active:
        return model
    device_ids = [info.device.index] if info.device.type == "cuda" else None
    return DistributedDataParallel(
        model, device_ids=device_ids, find_unused_parameters=find_unused_parameters
    )


def unwrap(model: nn.Module) -> nn.Module:
    """The plain module inside DDP (and ``torch.compile``) wrappers."""
    while True:
        if isinstance(model, (DistributedDataParallel, nn.DataParallel)):
            model = model.module
        elif isinstance(model, TrainStep):
            model = model.model
        elif isinstance(getattr(model, "_orig_mod", None), nn.Module):
            model = model._orig_mod  # torch.compile
        else:
            return model


@overload
def all_reduce_mean(values: Tensor, info: DistInfo) -> Tensor: ...


@overload
def all_reduce_mean(values: Mapping[str, float], info: DistInfo) -> dict[str, float]: ...


def all_reduce_mean(
    values: Tensor | Mapping[str, float], info: DistInfo
) -> Tensor | dict[str, float]:
    """The mean over ranks of a tensor or of a dict of floats (every rank must pass the same
    keys). A single process gets its values back (a dict as a new dict of floats)."""
    if isinstance(values, Tensor):
        if not info.active:
            return values
        out = values.detach().clone().to(info.device)
        dist.all_reduce(out, op=dist.ReduceOp.SUM)
        return out / info.world_size
    keys = sorted(values)
    if not info.active or not keys:
        return {k: float(values[k]) for k in keys}
    packed = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=info.device)
    dist.all_reduce(packed, op=dist.ReduceOp.SUM)
    packed /= info.world_size
    return dict(zip(keys, packed.tolist(), strict=True))


def barrier(info: DistInfo) -> None:
    """Wait for every rank (nothing for a single process)."""
    if not info.active:
        return
    if info.backend == "nccl":
        dist.barrier(device_ids=[info.device.index])
    else:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    """Leave the process group if :func:`init_distributed` created it."""
    if info.owns_group and dist.is_initialized():
        dist.destroy_process_group()


def shard_indices(
    n: int,
    info: DistInfo,
    seed: int = 0,
    epoch: int = 0,
    shuffle: bool = True,
    per_rank_batch: int | None = None,
) -> list[int]:
    """This rank's share of ``range(n)``, the same on every call with the same arguments.

    The order is ``range(n)``, or a permutation seeded by ``(seed, epoch)`` when ``shuffle``.
    It is cut into global batches of ``per_rank_batch * world_size`` indices (one global batch
    of ``n`` when None; an incomplete last one is dropped so that ranks stay in step), and each
    global batch is split contiguously by rank. So chunk k of ``per_rank_batch`` indices of the
    result on rank r is ``order[k*B + r*b : k*B + (r+1)*b]`` (``b = per_rank_batch``,
    ``B = b * world_size``): the ranks together see exactly what one process sees with batch B.
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if shuffle:
        gen = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
        order = torch.randperm(n, generator=gen).tolist()
    else:
        order = list(range(n))
    w, r = info.world_size, info.rank
    if per_rank_batch is None:
        b = n // w
        return order[r * b : (r + 1) * b]
    if per_rank_batch <= 0:
        raise ValueError(f"per_rank_batch must be >= 1, got {per_rank_batch}")
    big = per_rank_batch * w
    out: list[int] = []
    for start in range(0, n - big + 1, big):
        lo = start + r * per_rank_batch
        out.extend(order[lo : lo + per_rank_batch])
    return out
