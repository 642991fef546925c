"""CPU training keeps freed tensor memory in the process instead of handing it back to the OS each step.

glibc serves allocations above its mmap threshold (dynamic, up to 32 MB) with fresh mmaps and trims freed heap
memory back; a training step's activations are then page-faulted in anew every iteration. On the demo's 2-core
AVX2 host this halves the minor faults and the system time per step (docs/benchmarks_engine.md).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1  # glibc malloc.h
M_MMAP_THRESHOLD = -3
_MMAP_MAX_THRESHOLD = 32 * 1024 * 1024  # glibc's cap for M_MMAP_THRESHOLD on 64-bit hosts
_TRIM_THRESHOLD = 1 << 30


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds; True where they were set (False off glibc, e.g. macOS)."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and other C libraries without mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, _MMAP_MAX_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, _TRIM_THRESHOLD))
