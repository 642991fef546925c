"""Static hit sets for the export: per camera, the BEV queries that may see it, baked as constant indices.

Which queries a camera sees (``SpatialCrossAttention``: any pillar reference point in front of it and
inside its image) depends on the BEV grid and pillar heights (the encoder's ``ref_points_3d``, constants
of the config), the input size and ``ego2img`` (a graph input). The images do not enter. So for a rig
whose ``ego2img`` stays near the calibrations given here, the sets are constants: the union of their
hits with a ``margin`` (a fraction of the image size on every side) is baked in, the graph samples only
those queries (static shapes, what ``gather_hits`` does eagerly), and it also returns ``hit_overflow``
(B,): the hits of the actual input outside the baked sets. A nonzero count means the input broke the
assumption (another rig, a recalibration); the predictors refuse such an output (``HitSetError``).
Within the sets the reads are exact (non-hit anchors weigh 0, as in the eager forms).
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import torch
import torch.nn as nn

from ..errors import BevstackError
from ..models.attention.spatial_cross import SpatialCrossAttention, project_reference_points

__all__ = ['DEFAULT_MARGIN', 'HIT_OVERFLOW', 'HitSetError', 'hit_mask', 'bake_hit_sets', 'baked_summary',
           'collect_overflow', 'check_overflow']

# 0.05 of the image on every side: baked from the first frame of the synthetic world's val split it
# covers every hit of its 60 frames (per-frame ego motion moves ego2img; 0.03 missed 19 hits), for
# ~9% more samples than the exact hit count (docs/benchmarks_deploy.md)
DEFAULT_MARGIN = 0.05
HIT_OVERFLOW = 'hit_overflow'  # the graph output: hits outside the baked sets, per sample


class HitSetError(BevstackError, ValueError):
    """An input whose cameras see BEV queries outside the hit sets baked into the export."""


def hit_mask(ref_points: torch.Tensor, ego2img: torch.Tensor, img_hw: Tuple[int, int], eps: float = 1e-5,
             margin: float = 0.0) -> torch.Tensor:
    """ref_points (1, Nq, D, 3); ego2img (S, N_cam, 4, 4) calibrations -> (N_cam, Nq) bool: queries with
    a reference point in front of the camera and inside its image grown by ``margin`` (fraction of W, H)
    in any of the S calibrations. margin 0: exactly the hits of ``project_reference_points``."""
    locs, _, depth = project_reference_points(ref_points.expand(ego2img.shape[0], -1, -1, -1), ego2img,
                                              img_hw, eps, return_depth=True)
    inside = (depth > eps) & (locs > -margin).all(-1) & (locs < 1 + margin).all(-1)  # (S, N_cam, Nq, D)
    return inside.any(-1).any(0)


def _encoders(model: nn.Module):
    """(encoder, its SpatialCrossAttention modules) for every encoder with pillar reference points."""
    for module in model.modules():
        if isinstance(getattr(module, 'ref_points_3d', None), torch.Tensor):
            attns = [m for m in module.modules() if isinstance(m, SpatialCrossAttention)]
            if attns:
                yield module, attns


def bake_hit_sets(model: nn.Module, calibrations: torch.Tensor, img_hw: Sequence[int],
                  margin: float = DEFAULT_MARGIN) -> Dict[str, object]:
    """In place: every ``SpatialCrossAttention`` samples the union of the hit sets of ``calibrations``
    ((S, N_cam, 4, 4) ego2img for images of ``img_hw``) grown by ``margin``. Returns the summary that
    export.json records (per-camera counts, sampled vs every query). None: nothing to bake."""
    calibrations = torch.as_tensor(calibrations, dtype=torch.float32)
    if calibrations.dim() == 3:
        calibrations = calibrations[None]
    if calibrations.dim() != 4 or calibrations.shape[-2:] != (4, 4):
        raise HitSetError(f'bake_hit_sets: calibrations must be (S, N_cam, 4, 4) ego2img, got '
                          f'{tuple(calibrations.shape)}')
    if not 0.0 <= margin < 1.0:
        raise HitSetError(f'bake_hit_sets: margin={margin!r} must be a fraction of the image in [0, 1)')
    hw = (int(img_hw[0]), int(img_hw[1]))
    summary = None
    for encoder, attns in _encoders(model):
        if calibrations.shape[1] != attns[0].num_cams:
            raise HitSetError(f'bake_hit_sets: {type(encoder).__name__} has {attns[0].num_cams} cameras, the '
                              f'calibrations {calibrations.shape[1]}')
        mask = hit_mask(encoder.ref_points_3d, calibrations, hw, attns[0].eps, margin)
        exact = hit_mask(encoder.ref_points_3d, calibrations, hw, attns[0].eps, 0.0)
        for attn in attns:
            attn.set_static_hits(mask)
        per_cam = mask.sum(1).tolist()
        summary = dict(per_camera=per_cam, sampled=int(sum(per_cam)), every_query=int(mask.numel()),
                       union_of_hits=exact.sum(1).tolist(), margin=float(margin),
                       calibrations=int(calibrations.shape[0]), img_hw=list(hw), layers=len(attns),
                       reference_ego2img=calibrations[0].tolist())  # a rig the graph accepts (tools/benchmark.py)
        encoder.hit_sets = summary  # read by the exporters (export.json)
    return summary


def baked_summary(model: nn.Module) -> Optional[dict]:
    """What ``bake_hit_sets`` recorded on the model's encoder (None: the export samples every query)."""
    for encoder, attns in _encoders(model):
        if attns[0].static_hits is not None:
            return getattr(encoder, 'hit_sets', None)
    return None


def collect_overflow(model: nn.Module) -> Optional[torch.Tensor]:
    """(B,) the last forward's hits outside the baked sets, summed over the layers; None: none baked."""
    counts = [m.hit_overflow for m in model.modules()
              if isinstance(m, SpatialCrossAttention) and m.static_hits is not None and m.hit_overflow is not None]
    return sum(counts[1:], counts[0]) if counts else None


def check_overflow(outputs: dict, summary: Optional[dict], source: str) -> dict:
    """Pop ``hit_overflow`` from a graph's outputs; raise ``HitSetError`` when any sample has one."""
    over = outputs.pop(HIT_OVERFLOW, None)
    if over is not None and np.any(np.asarray(over) > 0):
        raise HitSetError(
            f'{source}: the cameras of this input see {np.asarray(over).tolist()} BEV queries (summed over '
            f'layers, per sample) outside the hit sets baked into the export (export.json hit_sets: '
            f'margin {(summary or {}).get("margin")}, from {(summary or {}).get("calibrations")} calibrations): '
            f'its ego2img is not the rig the model was exported for. Export again with this rig\'s '
            f'calibrations (tools/export.py --hit-sets SPLIT), a larger --hit-margin, or --hit-sets none '
            f'(every query sampled, any calibration)')
    return outputs
