"""Distributed helpers: init from torchrun's environment, rank queries, reductions, rank-0 guards."""
from __future__ import annotations

import functools
import os
from typing import Any, Callable, Dict, List

import torch
import torch.distributed as dist

__all__ = ['init_dist', 'is_dist', 'get_rank', 'get_world_size', 'is_main_process', 'barrier',
           'all_reduce_mean', 'all_reduce_dict', 'all_gather_object', 'broadcast_object',
           'any_across_ranks', 'master_only', 'destroy_dist']

TORCHRUN_KEYS = ('RANK', 'WORLD_SIZE', 'LOCAL_RANK', 'MASTER_ADDR', 'MASTER_PORT')


def init_dist(launcher: str = 'none', backend: str | None = None) -> None:
    """Join the process group torchrun set up (``--launcher pytorch``); no-op for ``none``."""
    if launcher == 'none':
        return
    if launcher != 'pytorch':
        raise ValueError(f"--launcher must be 'none' or 'pytorch', got '{launcher}'")
    missing = [k for k in TORCHRUN_KEYS if k not in os.environ]
    if missing:
        raise RuntimeError(f'--launcher pytorch needs the torchrun environment; missing {missing}. '
                           f'Start with: torchrun --nproc_per_node=N tools/train.py CONFIG '
                           f'--launcher pytorch')
    if backend is None:
        backend = 'nccl' if torch.cuda.is_available() else 'gloo'
    if backend == 'nccl':
        torch.cuda.set_device(int(os.environ['LOCAL_RANK']))
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)


def destroy_dist() -> None:
    if is_dist():
        dist.destroy_process_group()


def is_dist() -> bool:
    return dist.is_available() and dist.is_initialized()


def get_rank() -> int:
    return dist.get_rank() if is_dist() else 0


def get_world_size() -> int:
    return dist.get_world_size() if is_dist() else 1


def is_main_process() -> bool:
    return get_rank() == 0


def barrier() -> None:
    if is_dist():
        dist.barrier()


def _comm_device() -> torch.device:
    """NCCL reduces CUDA tensors only; gloo takes CPU tensors."""
    if is_dist() and dist.get_backend() == 'nccl':
        return torch.device('cuda', torch.cuda.current_device())
    return torch.device('cpu')


def all_reduce_mean(value: torch.Tensor) -> torch.Tensor:
    """Mean of a tensor over ranks (a detached copy; the input is untouched)."""
    out = value.detach().clone().to(_comm_device())
    if is_dist():
        dist.all_reduce(out)
        out /= get_world_size()
    return out.to(value.device)


def all_reduce_dict(values: Dict[str, float]) -> Dict[str, float]:
    """Mean over ranks of a dict of floats (same keys on every rank), in one collective."""
    if not is_dist() or not values:
        return dict(values)
    keys = sorted(values)
    packed = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    packed = all_reduce_mean(packed)
    return {k: float(v) for k, v in zip(keys, packed.tolist())}


def any_across_ranks(flag: bool) -> bool:
    """True on every rank if ``flag`` is true on any rank (stop signals, NaN guards)."""
    if not is_dist():
        return bool(flag)
    t = torch.tensor([1.0 if flag else 0.0], device=_comm_device())
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def all_gather_object(obj: Any) -> List[Any]:
    """A list with every rank's ``obj`` (rank order); ``[obj]`` without distribution."""
    if not is_dist():
        return [obj]
    out: List[Any] = [None] * get_world_size()
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank ``src``'s ``obj`` on every rank."""
    if not is_dist():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def master_only(func: Callable) -> Callable:
    """Decorator: run ``func`` on rank 0 only (returns None elsewhere)."""
    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        if is_main_process():
            return func(*args, **kwargs)
        return None
    return wrapper
