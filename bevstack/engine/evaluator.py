"""Run a model over a dataloader in ``predict`` mode and feed the configured metrics.

Distributed: every rank predicts its shard (no padding, so nothing is counted twice), and each
step's (targets, predictions) are gathered to rank 0, which alone feeds the metrics; the scores
are broadcast back so every rank returns the same dict.
"""
from __future__ import annotations

import time
from typing import Any, Dict, List, Optional, Sequence

import torch
from torch import nn

from ..registry import METRICS
from .dist import all_gather_object, broadcast_object, is_dist, is_main_process

__all__ = ['to_device', 'to_cpu', 'build_metrics', 'run_inference', 'TASK_OF_METRIC']

# `tools/test.py --eval det map motion` picks metrics by task.
TASK_OF_METRIC = {'NuScenesDetectionMetric': 'det', 'BEVMapSegMetric': 'map',
                  'MotionMetric': 'motion'}

HEAVY_INPUT_KEYS = ('img',)  # not needed by metrics: never gathered across ranks


def to_device(obj: Any, device: torch.device) -> Any:
    """Move every tensor of a (nested) batch to ``device``; other values pass through."""
    if isinstance(obj, torch.Tensor):
        return obj.to(device, non_blocking=True)
    if isinstance(obj, dict):
        return {k: to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_device(v, device) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_device(v, device) for v in obj)
    return obj


def to_cpu(obj: Any) -> Any:
    """Detached CPU copies of every tensor in a nested structure."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_cpu(v) for v in obj)
    return obj


def metric_task(cfg: Dict[str, Any]) -> str:
    return cfg.get('task') or TASK_OF_METRIC.get(cfg.get('type'), str(cfg.get('type')))


def build_metrics(metric_cfgs: Sequence[Dict[str, Any]], dataset: Any,
                  tasks: Optional[Sequence[str]] = None) -> List[Any]:
    """Build ``evaluation.metrics`` for ``dataset``; ``tasks`` keeps only det / map / motion."""
    cfgs = [dict(c) for c in metric_cfgs or []]
    if tasks is not None:
        known = {metric_task(c) for c in cfgs}
        unknown = set(tasks) - known
        if unknown:
            raise KeyError(f'--eval {sorted(unknown)}: the config has no metric for these tasks; '
                           f'configured: {sorted(known)} (evaluation.metrics)')
        cfgs = [c for c in cfgs if metric_task(c) in tasks]
    for c in cfgs:
        c.pop('task', None)
    return [METRICS.build(c, dataset=dataset) for c in cfgs]


def _slim(batch: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in batch.items() if k not in HEAVY_INPUT_KEYS}


@torch.no_grad()
def run_inference(model: nn.Module, loader, metrics: Sequence[Any], device: torch.device,
                  sinks: Sequence[Any] = (), log=None) -> Dict[str, float]:
    """Predict over ``loader``; feed ``metrics`` (scored) and ``sinks`` (only ``process``d, e.g.
    a prediction recorder) on rank 0; return the merged metric dict on every rank."""
    was_training = model.training
    model.eval()
    n_steps = max(all_gather_object(len(loader)))
    it = iter(loader)
    bar = None
    if log is not None and log.enabled and log.use_tqdm:
        from tqdm import tqdm
        bar = tqdm(total=n_steps, desc='eval', dynamic_ncols=True)
    t0 = time.time()
    for _ in range(n_steps):
        batch = next(it, None)
        item = None
        if batch is not None:
            preds = to_cpu(model(to_device(batch, device), mode='predict'))
            item = (_slim(batch), preds)
        items = all_gather_object(item) if is_dist() else [item]
        if is_main_process():
            for got in items:
                if got is None:
                    continue
                for consumer in list(metrics) + list(sinks):
                    consumer.process(got[0], got[1])
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    results: Dict[str, float] = {}
    if is_main_process():
        for metric in metrics:
            scores = metric.compute()
            clash = set(scores) & set(results)
            if clash:
                raise KeyError(f'metrics report the same keys twice: {sorted(clash)}')
            results.update({k: float(v) for k, v in scores.items()})
        if log is not None:
            log.info(f'evaluated {len(loader.dataset)} samples in {time.time() - t0:.1f}s')
    results = broadcast_object(results)
    model.train(was_training)
    return results
