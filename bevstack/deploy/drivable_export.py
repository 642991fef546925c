"""The drivable-region family (ImageSegmentor: SegFormer, seed 002): the segmenter as a graph, the
depth-based rejection as the predictor's Python step.

Input ``img`` (B, 3, H, W) normalised; output ``seg_labels`` (B, H, W) int64 (argmax of the logits at
the input size, as ``SegFormerHead.predict``). The rejection (``DepthPlaneRejection``: RANSAC with an
early stop, seeded subsets, a data-dependent number of drivable points) is no graph op: its config goes
to export.json's ``postprocess`` and ``DrivableOnnxPredictor`` runs it on the batch's ``depth`` (B, H, W)
and ``intrinsic`` (B, 3, 3) as the eager model does (so are the contour and spline of
``DrivableContour``: OpenCV / shapely / scipy, run after ``predict`` by tools/drivable_demo.py).
"""
from __future__ import annotations

from typing import Dict

import torch
import torch.nn as nn

from ..errors import UsageError
from .map_export import MapOnnxPredictor, export_maps
from .prepare import prepare_for_export

__all__ = ['KINDS', 'DrivableExportWrapper', 'DrivableOnnxPredictor', 'export_drivable', 'export_sample',
           'export_cli']

KIND = 'drivable'


class DrivableExportWrapper(nn.Module):
    """img (B, 3, H, W) -> dict(seg_labels (B, H, W))."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, img: torch.Tensor) -> Dict[str, torch.Tensor]:
        return {'seg_labels': self.model.forward_tensor(dict(img=img)).argmax(1)}


def export_drivable(model: nn.Module, sample: Dict[str, torch.Tensor], out_dir: str, rejection: dict = None,
                    **kwargs):
    """``model`` (prepared) traced on ``sample['img']`` -> model.onnx + export.json (kind 'drivable');
    ``rejection``: the DepthPlaneRejection config the predictor runs (``None``: none)."""
    post = dict(rejection=dict(rejection)) if rejection else {}
    return export_maps(DrivableExportWrapper(model), dict(img=sample['img']), out_dir, KIND, postprocess=post,
                       **kwargs)


def export_sample(cfg, batch: int, img_size=None) -> dict:
    """Normalised noise images of ``img_size`` (H, W), else the config's ``img_wh`` (W, H)."""
    wh = cfg.get('img_wh')
    hw = tuple(img_size) if img_size else (tuple(wh)[::-1] if wh else ())
    if len(hw) != 2:
        raise UsageError(f'{cfg.filename}: no img_wh in the config; pass --img-size H W')
    g = torch.Generator().manual_seed(0)
    return dict(img=torch.randn(batch, 3, *hw, generator=g))


def export_cli(cfg, model, args, **provenance):
    if args.hit_sets or args.hit_margin is not None:
        raise UsageError('--hit-sets / --hit-margin are for the camera detection models, not an ImageSegmentor')
    sample = export_sample(cfg, args.batch, args.img_size)
    prepare_for_export(model)
    rejection = (cfg.to_dict()['model'].get('rejection') if model.rejection is not None else None)
    return export_drivable(model, sample, args.out, rejection, opset=args.opset, dynamic_batch=args.dynamic_batch,
                           **provenance)


class DrivableOnnxPredictor(MapOnnxPredictor):
    """``predict(batch)`` -> per sample ``sample_token``, ``seg_labels`` (H, W) and, with a rejection in
    export.json and ``depth`` in the batch, ``seg_labels_rejected`` and ``plane_found``: what
    ``ImageSegmentor.predict`` returns, so DrivableSegMetric scores it."""

    KIND = KIND

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        cfg = self.manifest.postprocess.get('rejection')
        self.rejection = None
        if cfg:
            import bevstack.postprocess  # noqa: F401  (registers the post-processors)
            from ..registry import POSTPROCESSORS
            self.rejection = POSTPROCESSORS.build(dict(cfg))

    def predict(self, batch: dict):
        from ..models.detectors.image_segmentor import reject
        results = super().predict(batch)
        if self.rejection is not None and 'depth' in batch:
            for i, res in enumerate(results):
                res.update(reject(self.rejection, res['seg_labels'], batch, i))
        return results


KINDS = {KIND: DrivableOnnxPredictor}
