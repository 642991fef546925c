"""Worker-process count of the world generators (fork-based pools)."""
from __future__ import annotations

import multiprocessing as mp
import os


def worker_count(n_jobs: int, workers: int | None = None) -> int:
    """Worker processes: `workers`, else BEVSTACK_RENDER_WORKERS, else all cores; at most n_jobs;
    1 where fork is unavailable."""
    if 'fork' not in mp.get_all_start_methods():
        return 1
    if workers is None:
        workers = int(os.environ.get('BEVSTACK_RENDER_WORKERS', os.cpu_count() or 1))
    return max(1, min(int(workers), n_jobs))
