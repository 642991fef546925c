"""The semantic/elevation family (CoarseFineBEVDetector, seed 000): its dense inference path as one graph.

Inputs what a deployed robot gives: ``img`` (B, N_cam, 3, H, W) normalised and ``ego2img``
(B, N_cam, 4, 4), the calibration SparseFeaturePulling projects with. Outputs the decoded maps of
each head, as the eager ``predict``: ``sem_labels`` (B, H, W) int64 and ``sem_probs`` (B, K, H, W)
(SemanticBEVHead), ``elev`` (B, H, W) float metres (``ElevationBinHead.decode``, whatever its mode).
Only the dense sampler mode exports (``val_mode='dense'``, the configs' inference): the sampled modes
draw random cells (``torch.rand``), which a trace would freeze into constants.
"""
from __future__ import annotations

from typing import Dict

import torch
import torch.nn as nn

from ..errors import UsageError
from .map_export import MapOnnxPredictor, export_maps
from .manifest import ManifestError
from .prepare import prepare_for_export

__all__ = ['KINDS', 'SemElevExportWrapper', 'SemElevOnnxPredictor', 'export_semelev', 'export_sample', 'export_cli']

KIND = 'semelev'
INPUT_NAMES = ('img', 'ego2img')


def _sem_maps(head: nn.Module, logits: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {'sem_labels': logits.argmax(1), 'sem_probs': logits.softmax(1)}  # SemanticBEVHead.predict, batched


def _elev_maps(head: nn.Module, logits: torch.Tensor) -> Dict[str, torch.Tensor]:
    return {'elev': head.decode(logits)}


# head type -> its batched decode (the same tensors as the head's per-sample ``predict``)
HEAD_DECODES = {'SemanticBEVHead': _sem_maps, 'ElevationBinHead': _elev_maps}


class SemElevExportWrapper(nn.Module):
    """(img, ego2img) -> dict of the heads' decoded (B, ...) maps, in the heads' order."""

    def __init__(self, model: nn.Module):
        super().__init__()
        mode = getattr(model.sampler, 'val_mode', None)
        if mode != 'dense':
            raise NotImplementedError(f"{type(model).__name__}: sampler.val_mode={mode!r} does not export: its "
                                      "cells are random draws (torch.rand in CoarseFineSampler._random_fill) that "
                                      "a trace would freeze into constants; set model.sampler.val_mode='dense', "
                                      "the configs' inference (issue 27, docs/deployment.md)")
        for name in model.head_order:
            kind = type(model.heads[name]).__name__
            if kind not in HEAD_DECODES:
                raise NotImplementedError(f'heads.{name} ({kind}) has no export decode (semelev_export.HEAD_DECODES '
                                          f'has {sorted(HEAD_DECODES)}; issue 27)')
        self.model = model

    def forward(self, img: torch.Tensor, ego2img: torch.Tensor) -> Dict[str, torch.Tensor]:
        m = self.model
        batch = dict(img=img, ego2img=ego2img)  # no metas: the image size is img's (as the eager fallback)
        feats = m.image_features(batch)
        cells = m.sampler.coarse(img.shape[0], img.device, training=False)  # dense: every cell, in order
        cell_feats, _ = m.pulling.cell_features(feats, ego2img, tuple(img.shape[-2:]), cells)  # (B, HW, C)
        # bev_at scatters the cells into the map and a bool mask of the seen ones (which the TorchScript
        # exporter cannot trace: aten::scatter_ with a bool source); every cell in order is the identity
        h, w = m.sampler.bev_size
        bev = m.bev_backbone(cell_feats.transpose(1, 2).reshape(img.shape[0], -1, h, w))
        out: Dict[str, torch.Tensor] = {}
        for name in m.head_order:
            head = m.heads[name]
            out.update(HEAD_DECODES[type(head).__name__](head, head(bev)))
        return out


def export_semelev(model: nn.Module, sample: Dict[str, torch.Tensor], out_dir: str, **kwargs):
    """``model`` (prepared) traced on ``sample`` (img, ego2img) -> model.onnx + export.json (kind 'semelev')."""
    return export_maps(SemElevExportWrapper(model), {n: sample[n] for n in INPUT_NAMES}, out_dir, KIND, **kwargs)


def export_sample(cfg, model, batch: int, img_size=None) -> dict:
    """Normalised noise images and the synthetic robot rig's ego2img (4 cameras, 0.6 m up, 90 deg field of
    view: datasets/synthetic/core/rig.py) at ``img_size`` (H, W) or the config's ``img_size``."""
    import numpy as np
    from bevstack.datasets.synthetic.core.rig import robot_rig
    from bevstack.geometry import camera_ego2img
    hw = tuple(img_size or cfg.get('img_size') or ())
    if len(hw) != 2:
        raise UsageError(f'{cfg.filename}: no img_size in the config; pass --img-size H W (the robot world '
                         'renders 240 320 by default)')
    cals = robot_rig((hw[1], hw[0])).values()  # image_size is (W, H)
    rig = torch.as_tensor(np.stack([camera_ego2img(c['intrinsic'], c['cam2ego']) for c in cals]), dtype=torch.float32)
    g = torch.Generator().manual_seed(0)
    return dict(img=torch.randn(batch, rig.shape[0], 3, *hw, generator=g), ego2img=rig[None].repeat(batch, 1, 1, 1))


def export_cli(cfg, model, args, **provenance):
    if args.hit_sets or args.hit_margin is not None:
        raise UsageError('--hit-sets / --hit-margin are for the camera detection models; a '
                         f'{type(model).__name__} samples every BEV cell')
    sample = export_sample(cfg, model, args.batch, args.img_size)
    prepare_for_export(model)
    return export_semelev(model, sample, args.out, opset=args.opset, dynamic_batch=args.dynamic_batch, **provenance)


class SemElevOnnxPredictor(MapOnnxPredictor):
    """``predict(batch)`` -> per sample ``sample_token``, ``sem_labels`` (H, W), ``sem_probs``, ``elev``
    (H, W): what ``CoarseFineBEVDetector.predict`` returns, so SemanticElevationMetric scores it."""

    KIND = KIND

    def predict(self, batch: dict):
        hw = tuple(self.manifest.inputs['img']['shape'][-2:])
        for meta in batch.get('metas') or []:  # eager projects with metas' img_shape, the graph with img's
            if 'img_shape' in meta and tuple(int(v) for v in meta['img_shape'][:2]) != hw:
                raise ManifestError(f"{self.path}: metas img_shape {tuple(meta['img_shape'][:2])} differs from the "
                                    f'exported image size {hw}: the graph projects onto {hw} images')
        return super().predict(batch)


KINDS = {KIND: SemElevOnnxPredictor}
