"""Small stand-ins of a dataset, a detector and a metric that follow docs/architecture.md's
batch contract, so the engine's tests run in seconds (imported via ``custom_imports``)."""
from __future__ import annotations

import os
import time

import torch
from torch import nn

from bevstack.constants import DETECTION_CLASSES, MAP_CLASSES
from bevstack.registry import DATASETS, METRICS, MODELS

N_FUT = 12


def _collate(samples):
    """Stack fixed-shape tensors, keep variable-length targets as lists (the contract's collate)."""
    out = {k: torch.stack([s[k] for s in samples]) for k in ('img', 'ego2img', 'gt_map')}
    for k in ('gt_boxes', 'gt_labels', 'gt_attrs', 'gt_traj', 'gt_traj_mask'):
        out[k] = [s[k] for s in samples]
    out['metas'] = [s['meta'] for s in samples]
    return out


@DATASETS.register_module(force=True)
class ToyBEVDataset:
    """Contract-shaped samples whose map target is a function of the image (so it is learnable)."""

    collate_fn = staticmethod(_collate)

    def __init__(self, num_samples=8, num_cams=2, img_size=(8, 8), map_size=(4, 4), sleep=0.0,
                 data_root=None, split='train'):
        if data_root is not None and not os.path.isdir(data_root):
            raise FileNotFoundError(f'data root {data_root} does not exist')
        self.num_samples, self.num_cams = num_samples, num_cams
        self.img_size, self.map_size, self.sleep, self.split = img_size, map_size, sleep, split

    def __len__(self):
        return self.num_samples

    def __getitem__(self, idx):
        if self.sleep:
            time.sleep(self.sleep)
        gen = torch.Generator().manual_seed(idx)
        img = torch.randn(self.num_cams, 3, *self.img_size, generator=gen)
        img = img + 0.05 * torch.randn_like(img)  # augmentation: the global (per-sample seeded) RNG
        level = img[:, 0].mean()
        gt_map = (torch.zeros(len(MAP_CLASSES), *self.map_size) + (level > 0).float()).to(torch.uint8)
        m = idx % 3 + 1
        boxes = torch.rand(m, 9, generator=gen) * 10
        return dict(img=img, ego2img=torch.eye(4).repeat(self.num_cams, 1, 1), gt_map=gt_map,
                    gt_boxes=boxes, gt_labels=torch.arange(m) % len(DETECTION_CLASSES),
                    gt_attrs=torch.full((m,), -1), gt_traj=torch.zeros(m, N_FUT, 2),
                    gt_traj_mask=torch.ones(m, N_FUT, dtype=torch.bool),
                    meta=dict(sample_token=f'{self.split}_{idx:04d}', ego2global=torch.eye(4).tolist()))


@MODELS.register_module(force=True)
class ToyBEVDetector(nn.Module):
    """A conv 'backbone', a norm, a temperature and two heads; ``forward(batch, mode)``."""

    def __init__(self, embed_dims=8, num_queries=2, dropout=0.1, nan_at_call=None):
        super().__init__()
        self.embed_dims, self.num_queries, self.nan_at_call = embed_dims, num_queries, nan_at_call
        self.img_backbone = nn.Conv2d(3, embed_dims, 3, padding=1)
        self.norm = nn.LayerNorm(embed_dims)
        self.drop = nn.Dropout(dropout)
        self.temperature = nn.Parameter(torch.ones(()))
        self.box_head = nn.Linear(embed_dims, num_queries * 9)
        self.map_head = nn.Linear(embed_dims, len(MAP_CLASSES))
        self.calls = 0

    def _features(self, img):  # (B, N_cam, 3, H, W) -> (B, C)
        b, n = img.shape[:2]
        x = self.img_backbone(img.flatten(0, 1)).mean((2, 3)).view(b, n, -1).mean(1)
        return self.drop(self.norm(x)) * self.temperature

    def forward(self, batch, mode='loss'):
        feat = self._features(batch['img'])
        boxes = self.box_head(feat).view(-1, self.num_queries, 9)  # (B, Q, 9)
        map_logit = self.map_head(feat)  # (B, N_map)
        if mode == 'loss':
            self.calls += 1
            target = torch.stack([b.mean(0) for b in batch['gt_boxes']])  # (B, 9)
            det = ((boxes.mean(1) - target) ** 2).mean()
            map_t = batch['gt_map'].float().mean((2, 3))
            seg = nn.functional.binary_cross_entropy_with_logits(map_logit, map_t)
            if self.nan_at_call is not None and self.calls == self.nan_at_call:
                det = det * float('nan')
            return {'det.loss_box': det, 'map.loss_bce': seg, 'det.num_gt': torch.tensor(1.0)}
        hm, wm = batch['gt_map'].shape[-2:]
        probs = map_logit.sigmoid()[:, :, None, None].expand(-1, -1, hm, wm)
        out = []
        for i, meta in enumerate(batch['metas']):
            q = self.num_queries
            out.append(dict(sample_token=meta['sample_token'], boxes=boxes[i].detach(),
                            scores=torch.full((q,), 0.5), labels=torch.zeros(q, dtype=torch.long),
                            attrs=torch.full((q,), -1), map_probs=probs[i].contiguous(),
                            trajs=torch.zeros(q, 6, N_FUT, 2), traj_scores=torch.full((q, 6), 1 / 6)))
        return out


@METRICS.register_module(force=True)
class ToyMapMetric:
    """Mean absolute error of map probabilities against the GT map, over the whole split."""

    def __init__(self, dataset=None):
        self.dataset = dataset
        self.err, self.n, self.tokens = 0.0, 0, []

    def process(self, batch, predictions):
        for gt, pred in zip(batch['gt_map'], predictions):
            self.err += float((pred['map_probs'] - gt.float()).abs().mean())
            self.n += 1
            self.tokens.append(pred['sample_token'])

    def compute(self):
        if len(set(self.tokens)) != len(self.tokens):
            raise AssertionError(f'a sample was scored twice: {self.tokens}')
        mae = self.err / max(self.n, 1)
        return {'toy/map_mae': mae, 'toy/map_score': 1 - mae, 'toy/num_samples': float(self.n)}
