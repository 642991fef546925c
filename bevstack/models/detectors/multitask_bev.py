"""MultiTaskBEVDetector: images -> backbone -> neck -> BEV encoder -> a dict of task heads.

Heads are built by name from ``heads=dict(det=..., map=..., motion=...)`` and all follow one
protocol (docs/models.md): ``head.loss(bev, batch, context) -> dict`` and
``head.predict(bev, batch, context) -> list of per-sample dicts``. ``context`` is a dict shared
by the heads of one forward pass; a head that reads another's outputs declares
``requires = ('det',)`` and runs after it. Adding a head needs no change here.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch
import torch.nn as nn

from ...registry import BACKBONES, DETECTORS, ENCODERS, HEADS, NECKS
from .modes import run_mode
from ..utils.precision import PRECISIONS, conv_autocast

__all__ = ['MultiTaskBEVDetector', 'order_heads']


def order_heads(heads: Dict[str, nn.Module]) -> List[str]:
    """Names in config order, moved after the heads they ``require``; clear error if one is missing."""
    order: List[str] = []
    visiting = set()

    def visit(name: str, chain: Sequence[str]) -> None:
        if name in order:
            return
        if name in visiting:
            raise ValueError(f'heads form a dependency cycle: {" -> ".join(list(chain) + [name])}')
        visiting.add(name)
        for dep in getattr(heads[name], 'requires', ()):
            if dep not in heads:
                raise KeyError(f"head '{name}' ({type(heads[name]).__name__}) requires head '{dep}', which "
                               f'is not in model.heads (present: {sorted(heads)}); add it or drop {name!r}')
            visit(dep, list(chain) + [name])
        order.append(name)

    for name in heads:
        visit(name, [])
    return order


@DETECTORS.register_module()
class MultiTaskBEVDetector(nn.Module):
    """Camera-only multi-task BEV model; ``forward(batch, mode='loss'|'predict'|'tensor')``."""

    def __init__(self, img_backbone: dict, bev_encoder: dict, heads: dict, img_neck: Optional[dict] = None,
                 task_weights: Optional[Dict[str, float]] = None, depth_net: Optional[dict] = None,
                 img_precision: Optional[str] = None):
        super().__init__()
        if img_precision not in PRECISIONS:
            raise ValueError(f'MultiTaskBEVDetector: img_precision must be one of {PRECISIONS}, '
                             f'got {img_precision!r}')
        # 'bf16': the backbone + neck under bfloat16 autocast where the device has native kernels
        # (models/utils/precision.py); the features leave it as fp32
        self.img_precision = img_precision
        self.img_backbone = BACKBONES.build(img_backbone)
        self.img_neck = NECKS.build(img_neck) if img_neck is not None else None
        # optional camera depth distribution (models/depth): a lifting prior for the encoder's
        # cross-attention, trained on LiDAR depth (``gt_depth`` from the PointsToDepth transform)
        self.depth_net = NECKS.build(depth_net) if depth_net is not None else None
        self.bev_encoder = ENCODERS.build(bev_encoder)
        built = {name: HEADS.build(cfg) for name, cfg in (heads or {}).items() if cfg is not None}
        if not built:
            raise ValueError('MultiTaskBEVDetector: model.heads is empty; configure at least one head')
        self.heads = nn.ModuleDict(built)
        self.head_order = order_heads(built)
        # a weight for a head that was left out (``heads.motion=None``) is simply unused
        self.task_weights = {name: float((task_weights or {}).get(name, 1.0)) for name in built}

    # -------------------------------------------------------------- features
    @staticmethod
    def _img_shape(batch: dict) -> tuple:
        """(H, W) of the network input, from ``metas[i]['img_shape']`` (all equal) or the tensor."""
        metas = batch.get('metas')
        if not metas:
            return tuple(batch['img'].shape[-2:])
        shapes = {tuple(int(v) for v in m['img_shape'][:2]) for m in metas}
        if len(shapes) != 1:
            raise ValueError(f'batch metas hold different img_shape values {sorted(shapes)}; the BEV '
                             f'encoder needs one input size per batch (resize in the pipeline)')
        return shapes.pop()

    def extract_bev(self, batch: dict) -> torch.Tensor:
        """img (B, N_cam, 3, H, W) + ego2img (B, N_cam, 4, 4) -> BEV features (B, C, bev_h, bev_w)."""
        img = batch['img']
        if img.ndim != 5:
            raise ValueError(f"batch['img'] must be (B, N_cam, 3, H, W), got {tuple(img.shape)}")
        b, n = img.shape[:2]
        with conv_autocast(self.img_precision, img.device, 'img_precision', 'the image backbone'):
            feats = self.img_backbone(img.flatten(0, 1))  # tuple of (B*N, C_l, H_l, W_l)
            if self.img_neck is not None:
                feats = self.img_neck(feats)
        mlvl = [f.float().view(b, n, *f.shape[1:]) for f in feats]  # (B, N_cam, C, H_l, W_l)
        if self.depth_net is None:
            return self.bev_encoder(mlvl, batch['ego2img'], self._img_shape(batch))
        depth_logits = self.depth_net(mlvl)  # (B, N_cam, D, H_f, W_f)
        batch['depth_logits'] = depth_logits  # read by loss() (which works on a copy of the batch)
        depth = dict(probs=depth_logits.softmax(2), range=self.depth_net.depth_range)
        return self.bev_encoder(mlvl, batch['ego2img'], self._img_shape(batch), depth=depth)

    # --------------------------------------------------------------- forward
    def forward(self, batch: dict, mode: str = 'loss'):
        return run_mode(self, batch, mode)

    def loss(self, batch: dict) -> Dict[str, torch.Tensor]:
        """Flat dict ``'{task}.{name}'`` of scalar losses, each multiplied by ``task_weights[task]``."""
        batch = dict(batch)  # extract_bev may add keys (depth_logits); the caller's dict stays as it was
        bev = self.extract_bev(batch)
        context: dict = {}
        losses: Dict[str, torch.Tensor] = {}
        if self.depth_net is not None:
            if 'gt_depth' not in batch:
                raise KeyError("MultiTaskBEVDetector has a depth_net but the batch has no 'gt_depth': add "
                               "dict(type='PointsToDepth', downsample=<the depth level's stride>) to the train "
                               'pipeline after the augmentations')
            losses['depth.loss_depth'] = self.depth_net.loss(batch['depth_logits'], batch['gt_depth'].to(bev))
        for name in self.head_order:
            weight = self.task_weights[name]
            for key, value in self.heads[name].loss(bev, batch, context).items():
                losses[f'{name}.{key}'] = value * weight if 'loss' in key else value
        return losses

    @torch.no_grad()
    def predict(self, batch: dict) -> List[dict]:
        """One dict per sample with the contract's keys of every configured head (CPU tensors)."""
        batch = dict(batch)
        bev = self.extract_bev(batch)
        metas = batch.get('metas') or [{} for _ in range(bev.shape[0])]
        results = [dict(sample_token=m.get('sample_token')) for m in metas]
        context: dict = {}
        for name in self.head_order:
            parts = self.refine_predictions(name, self.heads[name].predict(bev, batch, context), batch, context)
            for res, part in zip(results, parts):
                res.update({k: v.detach().cpu() if torch.is_tensor(v) else v for k, v in part.items()})
        return results

    def decode_tensors(self, batch: dict) -> Dict[str, torch.Tensor]:
        """Fixed-size batched outputs of every head's ``decode`` (boxes (B, K, 9), ..., ``valid`` (B, K),
        map_probs, trajs): tensors only, the graph ``bevstack.deploy`` exports; ``predict`` is their
        valid rows per sample."""
        batch = dict(batch)
        return self.decode_heads(self.extract_bev(batch), batch, self.head_order, {})

    def decode_heads(self, bev: torch.Tensor, batch: dict, names: Sequence[str], context: dict) -> Dict[str, torch.Tensor]:
        """The ``decode`` outputs of the heads ``names`` (in that order) sharing ``context``."""
        out: Dict[str, torch.Tensor] = {}
        for name in names:
            head = self.heads[name]
            if not hasattr(head, 'decode'):
                raise NotImplementedError(f'heads.{name} ({type(head).__name__}) has no tensor-only decode(bev, '
                                          f'batch, context), so the model cannot be exported (docs/deployment.md)')
            out.update(head.decode(bev, batch, context))
        return out

    def refine_predictions(self, name: str, parts: List[dict], batch: dict, context: dict) -> List[dict]:
        """Hook between heads at inference (the temporal detector's history velocity); identity here."""
        return parts

    def forward_tensor(self, batch: dict) -> Dict[str, object]:
        """Raw outputs: ``bev`` and ``head(bev)`` of every head that needs no other head."""
        batch = dict(batch)
        bev = self.extract_bev(batch)
        out: Dict[str, object] = dict(bev=bev)
        for name in self.head_order:
            if not getattr(self.heads[name], 'requires', ()):
                out[name] = self.heads[name](bev)
        return out
