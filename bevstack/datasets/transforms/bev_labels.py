"""Semantic + elevation BEV labels in the pipeline: `LoadBEVLabels` (the npz of
tools/create_bev_labels.py), `RotateFlipBEVLabels` (a BEV rotation / flip of every label layer and
of ``ego2img``) and `FormatSemElev` (FormatSample plus the label tensors and ``meta['in_train']``)."""
from __future__ import annotations

import os
import random
import zipfile
from typing import Any, Dict, Sequence

import numpy as np
import torch

from bevstack.geometry import bev_aug_matrix, bev_grid_to_ego
from bevstack.registry import TRANSFORMS

from ..bev_labels.params import read_label_params
from ..errors import SampleLoadError
from .bev_aug import apply_bev_aug
from .formatting import FormatSample

# results key: (npz key, fill value of cells with no label)
LABEL_LAYERS = {'gt_sem': ('semantic', 255), 'gt_elev': ('elev_max_ground', np.nan),
                'gt_min_ground': ('elev_min_ground', np.nan), 'gt_ceiling': ('ceiling', np.nan)}


@TRANSFORMS.register_module()
class LoadBEVLabels:
    """``<data_root>/<label_dir>/<token>.npz`` -> ``gt_sem`` (H, W) uint8 (255 ignore), ``gt_elev``
    (max ground), ``gt_min_ground``, ``gt_ceiling`` float32 (NaN invalid) and ``bev_label_meta``
    (range, res from the folder's params.json)."""

    def __init__(self, label_dir: str = 'bev_labels'):
        self.label_dir = label_dir
        self._params = {}

    def _meta(self, folder: str) -> dict:
        if folder not in self._params:
            params = read_label_params(folder)
            cfg = params['config'] if params else {'range': 20.0, 'res': 0.1}
            self._params[folder] = {'range': float(cfg['range']), 'res': float(cfg['res'])}
        return self._params[folder]

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        folder = os.path.join(results.get('data_root', ''), self.label_dir)
        path = os.path.join(folder, f"{results['token']}.npz")
        if not os.path.isfile(path):
            raise SampleLoadError(f"BEV labels {path} of sample {results['token']} do not exist; run "
                                  f"tools/create_bev_labels.py --dataroot {results.get('data_root')} --version V",
                                  results['token'], path)
        try:
            with np.load(path) as data:
                for key, (name, _) in LABEL_LAYERS.items():
                    results[key] = data[name].copy()
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as err:  # cut, corrupt or from another version
            raise SampleLoadError(f"BEV labels {path} of sample {results['token']} cannot be read ({err}); "
                                  f"regenerate them with tools/create_bev_labels.py", results['token'], path) from err
        results['bev_label_meta'] = self._meta(folder)
        return results


def warp_label_layers(results: Dict[str, Any], aug: np.ndarray) -> None:
    """Move every label layer so that content at ego point p lands at ``aug @ p`` (nearest cell;
    exact for 90-degree rotations and flips on the square grid); cells from outside get the fill."""
    meta = results['bev_label_meta']
    half = meta['range'] / 2
    n = results['gt_sem'].shape[0]
    centres = bev_grid_to_ego((-half, -half, half, half), (n, n)).reshape(-1, 2)
    inv = np.linalg.inv(aug)
    src = centres @ inv[:2, :2].T + inv[:2, 3]
    idx = np.floor((src + half) / meta['res']).astype(np.int64)
    inside = (idx >= 0).all(1) & (idx < n).all(1)
    flat = np.where(inside, idx[:, 0] * n + idx[:, 1], 0)
    for key, (_, fill) in LABEL_LAYERS.items():
        if key in results:
            layer = results[key]
            results[key] = np.where(inside, layer.ravel()[flat], fill).astype(layer.dtype).reshape(layer.shape)


@TRANSFORMS.register_module()
class RotateFlipBEVLabels:
    """Random rotation about +z from `rotations` (degrees) and x / y flips with probabilities
    `flip_x`, `flip_y`, applied to the label layers, ``ego2img`` and ``bev_aug`` (after LoadBEVLabels)."""

    def __init__(self, rotations: Sequence[float] = (0, 90, 180, 270), flip_x: float = 0.5, flip_y: float = 0.5):
        self.rotations, self.flip_x, self.flip_y = tuple(rotations), float(flip_x), float(flip_y)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        if 'bev_label_meta' not in results:
            raise KeyError("RotateFlipBEVLabels: no label layers in the sample; put dict(type='LoadBEVLabels') before it")
        aug = bev_aug_matrix(np.deg2rad(random.choice(self.rotations)), 1.0, random.random() < self.flip_x,
                             random.random() < self.flip_y)
        warp_label_layers(results, aug)
        return apply_bev_aug(results, aug)


@TRANSFORMS.register_module()
class FormatSemElev:
    """FormatSample, then ``gt_sem`` int64, ``gt_elev`` (+ min ground, ceiling) float32 tensors,
    ``lidar_bev`` bool (when LidarBEVMask ran) and ``meta['in_train']`` / ``meta['environment']``."""

    def __init__(self):
        self.base = FormatSample()

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        sample = self.base(results)
        for key in LABEL_LAYERS:
            if key in results:
                dtype = torch.int64 if key == 'gt_sem' else torch.float32
                sample[key] = torch.as_tensor(np.asarray(results[key]), dtype=dtype)
        if 'lidar_bev' in results:  # LidarBEVMask: the coarse cells of the sampler's lidar mode
            sample['lidar_bev'] = torch.as_tensor(np.asarray(results['lidar_bev']), dtype=torch.bool)
        sample['meta'].update(in_train=bool(results.get('in_train', False)), environment=results.get('environment'))
        return sample
