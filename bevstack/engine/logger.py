"""Run logging: ``log.txt`` (human), ``metrics.jsonl`` (one JSON object per record), a tqdm bar on
a terminal or plain periodic lines otherwise (CI), TensorBoard events when it is installed."""
from __future__ import annotations

import json
import math
import os
import resource
import sys
import time
from typing import Any, Dict, Optional

import torch

from .dist import is_main_process

__all__ = ['RunLogger', 'peak_memory_mb']


def peak_memory_mb(device: torch.device | None = None) -> float:
    """Peak CUDA memory allocated on a GPU; peak resident set size of this process on CPU."""
    if device is not None and device.type == 'cuda':
        return torch.cuda.max_memory_allocated(device) / 2 ** 20
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024.0 if sys.platform != 'darwin' else rss / 2 ** 20  # Linux reports KiB


def _json_value(v: Any) -> Any:
    if isinstance(v, torch.Tensor):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)  # strict JSON has no NaN / inf
    return v


def _keep_record(line: str, last_iter: int) -> bool:
    """A whole JSON line whose ``iter`` (if any) is at most ``last_iter``."""
    if not line.endswith('\n'):
        return False  # the write a kill interrupted
    try:
        rec = json.loads(line)
    except ValueError:
        return False
    it = rec.get('iter') if isinstance(rec, dict) else None
    return not isinstance(it, int) or it <= last_iter


class RunLogger:
    """Writes on rank 0 only; other ranks get a silent logger."""

    def __init__(self, work_dir: Optional[str], total_iters: int = 0, use_tqdm: Optional[bool] = None,
                 tensorboard: bool = True):
        self.enabled = is_main_process() and work_dir is not None
        self.work_dir = work_dir
        self.total_iters = total_iters
        self.use_tqdm = sys.stdout.isatty() if use_tqdm is None else use_tqdm
        self._bar = None
        self._tb = None
        self._txt = self._jsonl = None
        self._console = True
        if not self.enabled:
            return
        os.makedirs(work_dir, exist_ok=True)
        self._txt = open(os.path.join(work_dir, 'log.txt'), 'a', encoding='utf-8')
        self._jsonl = open(os.path.join(work_dir, 'metrics.jsonl'), 'a', encoding='utf-8')
        if tensorboard:
            try:  # optional extra: pip install bevstack[tensorboard]
                from torch.utils.tensorboard import SummaryWriter
                self._tb = SummaryWriter(os.path.join(work_dir, 'tensorboard'))
            except ImportError:
                self._tb = None

    # ------------------------------------------------------------------ text
    def info(self, msg: str) -> None:
        """A human line: console (above the bar) and log.txt."""
        if not is_main_process():
            return
        line = f'{time.strftime("%Y-%m-%d %H:%M:%S")} {msg}'
        if self._console:
            try:
                if self._bar is not None:
                    self._bar.write(line)
                else:
                    print(line, flush=True)
            except (BrokenPipeError, OSError):  # the reader of stdout went away: keep the file log
                self._console = False
        if self._txt is not None:
            self._txt.write(line + '\n')
            self._txt.flush()

    # --------------------------------------------------------------- records
    def record(self, values: Dict[str, Any], step: int) -> None:
        """One JSON object per line in metrics.jsonl (+ TensorBoard scalars)."""
        if not self.enabled:
            return
        clean = {k: _json_value(v) for k, v in values.items()}
        self._jsonl.write(json.dumps(clean) + '\n')
        self._jsonl.flush()
        if self._tb is not None:
            for k, v in clean.items():
                if isinstance(v, (int, float)) and k not in ('iter', 'epoch'):
                    self._tb.add_scalar(k, v, step)

    def truncate_records(self, last_iter: int) -> int:
        """Drop the metrics.jsonl records past ``last_iter`` and a torn last line, so that after a
        resume the file describes one run; returns how many lines were dropped."""
        if not self.enabled:
            return 0
        path = os.path.join(self.work_dir, 'metrics.jsonl')
        self._jsonl.close()
        with open(path, encoding='utf-8') as f:
            lines = f.readlines()
        kept = [line for line in lines if _keep_record(line, last_iter)]
        if len(kept) != len(lines):
            tmp = f'{path}.tmp.{os.getpid()}'
            with open(tmp, 'w', encoding='utf-8') as f:
                f.writelines(kept)
            os.replace(tmp, path)
        self._jsonl = open(path, 'a', encoding='utf-8')
        return len(lines) - len(kept)

    # ------------------------------------------------------------------ bar
    def start_bar(self, initial: int) -> None:
        if self.enabled and self.use_tqdm:
            from tqdm import tqdm
            self._bar = tqdm(total=self.total_iters, initial=initial, dynamic_ncols=True,
                             desc='train', unit='it')

    def update_bar(self, loss: float, lr: float) -> None:
        if self._bar is not None:
            self._bar.set_postfix(loss=f'{loss:.4f}', lr=f'{lr:.2e}', refresh=False)
            self._bar.update(1)

    def close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def close(self) -> None:
        self.close_bar()
        for f in (self._txt, self._jsonl):
            if f is not None:
                f.close()
        self._txt = self._jsonl = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None
