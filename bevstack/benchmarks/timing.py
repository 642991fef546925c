"""Wall-clock timing shared by the benchmarks: one synchronised call, and the median of several."""
from __future__ import annotations

import statistics
import time
from typing import Any, Callable, Tuple

import torch


def _sync(device: str) -> None:
    if str(device).startswith('cuda'):
        torch.cuda.synchronize()


def timed_ms(fn: Callable[[], Any], device: str = 'cpu') -> float:
    """Milliseconds of one call of ``fn``; CUDA work is synchronised before and after."""
    _sync(device)
    start = time.perf_counter()
    fn()
    _sync(device)
    return (time.perf_counter() - start) * 1e3


def median_ms(fn: Callable[[], Any], runs: int, warmup: int = 1, device: str = 'cpu') -> Tuple[float, Any]:
    """Median milliseconds of ``runs`` calls after ``warmup`` untimed ones, and the last call's output."""
    out = None
    for _ in range(warmup):
        out = fn()
    times = []
    for _ in range(runs):
        _sync(device)
        start = time.perf_counter()
        out = fn()
        _sync(device)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times), out
