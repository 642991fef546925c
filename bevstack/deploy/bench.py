"""Side-by-side measurements of an exported model against eager: parity, metrics, latency, graph size."""
from __future__ import annotations

import os
import statistics
import time
from typing import Callable, Dict, List, Sequence

import torch
import torch.nn as nn

from .predictor import near_tie_perm, permute_rows
from .runtime import require
from .stream_parity import FORECAST_KEYS, TrackerRecorder, any_flip, decision_flips

__all__ = ['graph_stats', 'tensor_parity', 'metric_parity', 'interleaved_latency']


def graph_stats(path: str) -> dict:
    """Node count of the graph and the file size."""
    model = require('onnx').load(path)
    ops: Dict[str, int] = {}
    for node in model.graph.node:
        ops[node.op_type] = ops.get(node.op_type, 0) + 1
    top = dict(sorted(ops.items(), key=lambda kv: -kv[1])[:8])
    return dict(nodes=len(model.graph.node), file_mb=round(os.path.getsize(path) / 2 ** 20, 2), top_ops=top)


def tensor_parity(model: nn.Module, predictor, batches: Sequence[dict]) -> dict:
    """Over ``batches``: max |ORT - eager| of every decoded float output, the integer / mask outputs'
    mismatching elements, and whether every sample keeps the same boxes (valid mask and labels), after
    reordering the rows of near-equal scores that top-k ranked the other way (counted). With a tracker
    between the graphs (streaming), the forecasts are compared on the rows where both trackers decided
    alike; the others are counted (``tracker_decision_rows``, stream_parity.py) with their largest
    forecast difference."""
    worst: Dict[str, float] = {}
    same_kept, swapped, flips, flip_worst, where = True, 0, 0, 0.0, []
    recorders = [TrackerRecorder(getattr(m, 'history_velocity', None) if m is model else getattr(m, 'tracker', None))
                 for m in (model, predictor)]
    try:
        for frame, batch in enumerate(batches):
            with torch.no_grad():
                eager = model.decode_tensors(batch)
            raw = predictor.predict_tensors(batch)
            perm = near_tie_perm(eager, raw)  # rows of near-equal scores top-k ranked the other way
            got = permute_rows(raw, perm)
            swapped += int((perm != torch.arange(perm.shape[-1])).sum())
            taken = [r.take() for r in recorders]
            fields = decision_flips(taken[0], taken[1], eager['valid'], raw['valid'], perm) if all(taken) else {}
            flip = any_flip(fields) if fields else torch.zeros_like(eager['valid'])
            flips += int(flip.sum())
            where += flip_report(frame, fields, flip, eager, got)
            for key, value in eager.items():
                if value.dtype in (torch.bool, torch.int64):
                    diff = float((got[key] != value).sum())
                else:
                    err = (got[key].double() - value.double()).abs()
                    if key in FORECAST_KEYS and flip.any():
                        rows = err.flatten(2).amax(-1)  # (B, K)
                        flip_worst = max(flip_worst, float(rows[flip].max()))
                        err = rows[~flip]
                    diff = float(err.max()) if err.numel() else 0.0
                worst[key] = max(worst.get(key, 0.0), diff)
            same_kept &= bool(torch.equal(got['valid'], eager['valid']) and torch.equal(got['labels'], eager['labels']))
    finally:
        for r in recorders:
            r.close()
    return dict(max_abs=worst, same_kept_boxes=same_kept, batches=len(batches), near_tie_rows_reordered=swapped,
                tracker_decision_rows=flips, tracker_decision_rows_max_abs=flip_worst, tracker_decision_where=where)


def flip_report(frame: int, fields: Dict[str, torch.Tensor], flip: torch.Tensor, eager: dict, got: dict) -> List[dict]:
    """Per flipped row: the frame (batch index), sample, row, which tracker outputs differ, and how far
    apart that row's detector boxes (the tracker's input) and forecasts are."""
    out = []
    for b, k in flip.nonzero().tolist():
        out.append(dict(frame=frame, sample=b, row=k, differs=[n for n, m in fields.items() if m[b, k]],
                        boxes_max_abs=float((got['boxes'][b, k] - eager['boxes'][b, k]).abs().max()),
                        trajs_max_abs=float((got['trajs'][b, k] - eager['trajs'][b, k]).abs().max())))
    return out


def metric_parity(eager: Dict[str, float], ort: Dict[str, float]) -> dict:
    """Max |ORT - eager| over the metric keys both report (NaN / None pairs count as equal)."""
    diffs = {}
    for key in sorted(set(eager) & set(ort)):
        a, b = eager[key], ort[key]
        if a is None or b is None or a != a or b != b:
            diffs[key] = 0.0 if (a is None or a != a) and (b is None or b != b) else float('inf')
        else:
            diffs[key] = abs(a - b)
    return dict(max_abs=max(diffs.values()) if diffs else None, keys=len(diffs),
                worst_key=max(diffs, key=diffs.get) if diffs else None)


def interleaved_latency(runners: Dict[str, Callable[[], object]], warmup: int = 1, samples: int = 10) -> dict:
    """Median ms of each runner, called in turn every round (all see the same machine load)."""
    times: Dict[str, List[float]] = {name: [] for name in runners}
    for i in range(warmup + samples):
        for name, fn in runners.items():
            start = time.perf_counter()
            fn()
            if i >= warmup:
                times[name].append((time.perf_counter() - start) * 1000)
    return {name: dict(median_ms=round(statistics.median(t), 2), all_ms=[round(x, 1) for x in t])
            for name, t in times.items()}
