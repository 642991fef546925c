"""Per-stage figures of a LidarMaskBEVDetector config (``tools/benchmark.py CONFIG`` on an IndoorBEV config):
encoder / backbone / neck / head medians, backbone GFLOPs (``FlopCounterMode``) and, with ``train_step``, the
peak memory of one loss + backward (``with_cp`` toggles the backbone's activation checkpointing).

Input: a scan of ``n_points`` uniform in the config's range (the indoor world's 20k by default), plus, for the
train step, ``n_objects`` random rotated boxes whose footprints are the GT masks.
"""
from __future__ import annotations

import copy
import resource
import statistics
from typing import Dict, List

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from bevstack.datasets.transforms.footprint_raster import box_rings, rasterize_rings
from bevstack.benchmarks.timing import timed_ms


def random_scan(pc_range, n_points: int, n_objects: int, voxel_size, seed: int = 0) -> dict:
    """A batch of one scan (points in range, intensity 0..255) with GT boxes, labels and footprint masks."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(pc_range[:3]), np.asarray(pc_range[3:])
    pts = np.c_[rng.uniform(lo, hi, (n_points, 3)), rng.uniform(0, 255, n_points)].astype(np.float32)
    span = hi[:2] - lo[:2]
    boxes = np.zeros((n_objects, 9))
    boxes[:, :2] = lo[:2] + rng.uniform(0.1, 0.9, (n_objects, 2)) * span
    boxes[:, 2], boxes[:, 3:6] = 0.5, rng.uniform(0.3, 1.2, (n_objects, 3))
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, n_objects)
    masks = rasterize_rings(box_rings(boxes), range(n_objects), n_objects, pc_range, voxel_size)
    return dict(points=[torch.from_numpy(pts)], gt_boxes=[torch.from_numpy(boxes).float()],
                gt_labels=[torch.from_numpy(rng.integers(0, 9, n_objects))], gt_masks=[torch.from_numpy(masks)],
                metas=[dict(sample_token='random')])


def stage_times(model, batch: dict, samples: int, warmup: int, device: str) -> Dict[str, float]:
    """Median milliseconds of each stage (each timed on the previous stage's output), of the whole predict as
    configured (``total``: with mask AP's instance set, what tools/test.py runs) and of the deployed predict
    (``deploy_total``: ``model.head.instance_set=False``, the kept segments only; what a robot runs per scan)."""
    stages: Dict[str, List[float]] = {k: [] for k in ('encoder', 'backbone', 'neck', 'head', 'total', 'deploy_total')}
    configured = model.head.instance_set
    with torch.inference_mode():
        for i in range(warmup + samples):
            out = {}
            t = dict(encoder=timed_ms(lambda: out.update(x=model.point_encoder(batch['points'])), device))
            t['backbone'] = timed_ms(lambda: out.update(f=model.backbone(out['x'])), device)
            t['neck'] = timed_ms(lambda: out.update(b=model.neck(out['f'])), device)
            t['head'] = timed_ms(lambda: model.head.predict(out['b'], batch, {}), device)
            t['total'] = timed_ms(lambda: model(batch, mode='predict'), device)
            model.head.instance_set = False
            try:
                t['deploy_total'] = timed_ms(lambda: model(batch, mode='predict'), device)
            finally:
                model.head.instance_set = configured
            if i >= warmup:
                for k, v in t.items():
                    stages[k].append(v)
    return {f'{k}_ms_median': round(statistics.median(v), 2) for k, v in stages.items()}


def backbone_gflops(model, batch: dict) -> float:
    """GFLOPs of the backbone on the encoder's (B, C, H, W) map, counted on the meta device (shapes only)."""
    with torch.no_grad():
        bev = model.point_encoder(batch['points'])
        meta = copy.deepcopy(model.backbone).to('meta').eval()
        with FlopCounterMode(display=False) as counter:
            meta(bev.to('meta'))
    return round(counter.get_total_flops() / 1e9, 3)


def _rss_mb() -> float:
    with open('/proc/self/statm') as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2 ** 20


def train_step_peak_mb(model, batch: dict, device: str) -> Dict[str, object]:
    """Peak memory of one loss + backward: CUDA max_memory_allocated, or on CPU the rise of the process's
    max RSS above its RSS before the step (run it in a fresh process: the max RSS never goes down)."""
    model.train()
    if device == 'cuda':
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        before = torch.cuda.memory_allocated() / 2 ** 20
    else:
        before = _rss_mb()
    losses = model(batch, mode='loss')
    sum(losses.values()).backward()
    if device == 'cuda':
        torch.cuda.synchronize()
        peak = torch.cuda.max_memory_allocated() / 2 ** 20 - before
        kind = 'cuda max_memory_allocated during the step, above the allocation before it'
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - before
        kind = 'process max RSS during the step, above the RSS before it'
    return dict(train_peak_mem_mb=round(peak, 1), train_peak_mem_kind=kind)


def run_indoorbev_benchmark(model, cfg, samples: int = 5, warmup: int = 1, device: str = 'cpu',
                            train_step: bool = False, flops_only: bool = False, n_points: int = 20000,
                            n_objects: int = 20) -> dict:
    """The JSON fields of tools/benchmark.py for a LidarMaskBEVDetector."""
    enc = model.point_encoder
    pc_range = enc.pc_range
    batch = random_scan(pc_range, n_points, n_objects, enc.voxel_size)
    model = model.to(device)
    batch = {k: [v.to(device) if torch.is_tensor(v) else v for v in vals] for k, vals in batch.items()}
    result = dict(input=f'random scan: {n_points} points in {pc_range}, {n_objects} box footprints',
                  grid=list(enc.grid), device=device, threads=torch.get_num_threads(),
                  params_m=round(sum(p.numel() for p in model.parameters()) / 1e6, 3),
                  with_cp=bool(getattr(model.backbone, 'with_cp', False)))
    result['backbone_gflops'] = backbone_gflops(model.eval(), batch)
    if train_step:
        result.update(train_step_peak_mb(model, batch, device))
    elif not flops_only:
        result.update(stage_times(model.eval(), batch, samples, warmup, device))
    return result
