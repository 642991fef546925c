"""Per-stage timing of the drivable-region pipeline (issue 25 section 5): segmentation, stereo
depth (SGBM), depth-based rejection, contour + spline, and peak RSS, on one rendered off-road pair.

Used by ``tools/benchmark.py CONFIG --pipeline``. Without a checkpoint the model is untrained, so
rejection and contour run on the frame's GT labels (``labels_from`` says which).
"""
from __future__ import annotations

import platform
import resource
from typing import Dict, Optional, Tuple

import numpy as np
import torch

from bevstack.benchmarks.timing import median_ms

__all__ = ['render_pair', 'run_pipeline_benchmark']


def render_pair(size: Tuple[int, int], seed: int = 3, baseline: float = 0.12) -> Dict[str, np.ndarray]:
    """One off-road key frame (non-drivable patches on) at ``size=(W, H)``: left/right RGB, GT
    depth and labels, intrinsics."""
    from bevstack.datasets.synthetic.core.render import render_view
    from bevstack.datasets.synthetic.core.rig import stereo_rig
    from bevstack.datasets.synthetic.offroad.generate import STEREO_MOUNT, _labels
    from bevstack.datasets.synthetic.offroad.terrain import PALETTE, build_terrain
    from bevstack.geometry import make_transform, yaw_to_quat
    terrain = build_terrain(np.random.default_rng(seed), 12.0, flat=False)
    x = 2.0
    y = terrain.track.centre(x)
    ego = make_transform([x, y, terrain.field.height(x, y)], yaw_to_quat(terrain.track.heading(x)))
    rig = stereo_rig(size, baseline=baseline, **STEREO_MOUNT)
    sun = np.array([0.4, 0.2, 0.9]) / np.linalg.norm([0.4, 0.2, 0.9])
    views = [render_view(terrain.scene, ego @ cal['cam2ego'], cal['intrinsic'], size, PALETTE, sun,
                         np.random.default_rng(k), gain=1.0) for k, cal in enumerate(rig.values())]
    left = rig['CAM_STEREO_LEFT']
    labels = _labels(terrain, views[0], ego @ left['cam2ego'], left['intrinsic'], size)
    return dict(left=views[0]['rgb'], right=views[1]['rgb'], depth=views[0]['depth'], labels=labels,
                intrinsic=left['intrinsic'], baseline=baseline)


def run_pipeline_benchmark(model: torch.nn.Module, size: Tuple[int, int], samples: int = 5, warmup: int = 1,
                           device: str = 'cpu', trained: bool = False, stereo_cfg: Optional[dict] = None,
                           contour_cfg: Optional[dict] = None) -> Dict[str, object]:
    """Medians (ms) per stage at ``size=(W, H)`` and the process's peak RSS (MB)."""
    from bevstack.postprocess import DepthPlaneRejection, DrivableContour, StereoDepth
    frame = render_pair(size)
    mean, std = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])
    img = torch.from_numpy(((frame['left'] - mean) / std).transpose(2, 0, 1)).float()[None].to(device)
    model = model.to(device).eval()

    def seg():
        with torch.no_grad():
            return model({'img': img}, mode='tensor').argmax(1)[0].cpu().numpy()
    seg_ms, pred = median_ms(seg, samples, warmup, device)
    stereo = StereoDepth(**(stereo_cfg or {}))
    stereo_ms, depth = median_ms(lambda: stereo(frame['left'], frame['right'], frame['intrinsic'],
                                                 frame['baseline']), samples, warmup)
    labels = pred if trained else frame['labels']
    rejection = getattr(model, 'rejection', None) or DepthPlaneRejection()
    rej_ms, rej = median_ms(lambda: rejection(labels, depth, frame['intrinsic']), samples, warmup)
    contour = DrivableContour(**(contour_cfg or {}))
    mask = np.isin(rej['labels'], (1, 2))
    con_ms, _ = median_ms(lambda: contour(mask, frame['intrinsic'], rej['normal'], rej['offset']), samples, warmup)
    return dict(input_wh=list(size), seg_ms_median=round(seg_ms, 2), stereo_ms_median=round(stereo_ms, 2),
                rejection_ms_median=round(rej_ms, 2), contour_ms_median=round(con_ms, 2),
                rejection_contour_ms_median=round(rej_ms + con_ms, 2),
                total_ms_median=round(seg_ms + stereo_ms + rej_ms + con_ms, 2),
                peak_rss_mb=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                plane_found=bool(rej['plane_found']), labels_from='model' if trained else 'gt',
                device=device, threads=torch.get_num_threads(), samples=samples, host=platform.machine())
