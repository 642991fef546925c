"""Transforms of the drivable-region pipeline (one image per sample): load image / label / depth,
resize with the intrinsics, flip, format to tensors. Bad inputs name the file and the sample."""
from __future__ import annotations

import os
from typing import Any, Dict, Sequence, Tuple

import cv2
import numpy as np
import torch

from bevstack.registry import TRANSFORMS

from ..errors import SampleLoadError
from ..file_io import read_png, read_png16
from .loading import read_image

LABEL_VALUES = (0, 1, 2, 255)


def read_label(path: str, token: str, image_hw: Tuple[int, int]) -> np.ndarray:
    """uint8 label PNG through the shared checked reader (datasets/file_io.py: a missing, cut, corrupt
    or non-8-bit file raises SampleLoadError naming the file and the token); its shape must equal the
    image's and its values lie in {0, 1, 2, 255}."""
    lab = read_png(path, token, np.uint8)
    if lab.shape != tuple(image_hw):
        raise SampleLoadError(f'label {path} is {lab.shape} but the image of sample {token} is '
                              f'{tuple(image_hw)}: labels must have the image size', token, path)
    bad = np.setdiff1d(np.unique(lab), LABEL_VALUES)
    if len(bad):
        raise SampleLoadError(f'label {path} of sample {token} holds values {bad.tolist()} outside '
                              f'{list(LABEL_VALUES)} (0 background, 1 road, 2 semi-road, 255 ignore)', token, path)
    return lab


def read_depth(path: str, token: str, image_hw: Tuple[int, int]) -> np.ndarray:
    """float32 metres from a uint16 mm PNG (0 = none) through the shared checked reader
    (``read_png16``: a missing, cut, corrupt or 8-bit file names the file and the token); shape
    checked against the image."""
    img = read_png16(path, token)
    if img.shape != tuple(image_hw):
        raise SampleLoadError(f'depth {path} is {img.shape} but the image of sample {token} is '
                              f'{tuple(image_hw)}: depth must have the image size', token, path)
    return img.astype(np.float32) / 1000.0


@TRANSFORMS.register_module()
class LoadDrivableSample:
    """Read ``img`` (RGB), ``gt_seg`` (label) and ``depth`` (``depth_source='gt'``: the depth PNG;
    ``'sgbm'``: StereoDepth on the right image; None: none). Counts invalid depth (NaN, <= 0)."""

    def __init__(self, with_label: bool = True, depth_source: str = 'gt', stereo: dict = None):
        if depth_source not in ('gt', 'sgbm', None):
            raise ValueError(f"LoadDrivableSample: depth_source must be 'gt', 'sgbm' or None, got {depth_source!r}")
        self.with_label, self.depth_source = with_label, depth_source
        self.stereo = None
        if depth_source == 'sgbm':
            from bevstack.postprocess import StereoDepth
            self.stereo = StereoDepth(**(stereo or {}))

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        root, tok = results.get('data_root', ''), results.get('token', '?')
        img = read_image(os.path.join(root, results['img_path']), tok)
        results['img'], results['ori_shape'] = img, img.shape[:2]
        if self.with_label:
            results['gt_seg'] = read_label(os.path.join(root, results['label_path']), tok, img.shape[:2])
        if self.depth_source == 'gt':
            results['depth'] = read_depth(os.path.join(root, results['depth_path']), tok, img.shape[:2])
        elif self.depth_source == 'sgbm':
            if not results.get('right_path'):
                raise SampleLoadError(f"sample {tok} has no right image: depth_source='sgbm' needs the "
                                      'CAM_STEREO_RIGHT pair (create_data.py ... --stereo)', tok, results['img_path'])
            right = read_image(os.path.join(root, results['right_path']), tok, img.shape[:2])
            results['depth'] = self.stereo(img, right, results['intrinsic'], results.get('baseline'))
        if 'depth' in results:
            d = results['depth']
            results['n_invalid_depth'] = int((~(np.isfinite(d) & (d > 0))).sum())
            results['depth'] = np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
        return results


@TRANSFORMS.register_module()
class SegResize:
    """Resize to ``size=(W, H)``: image bilinear, label and depth nearest, intrinsics scaled."""

    def __init__(self, size: Sequence[int]):
        self.size = (int(size[0]), int(size[1]))

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        h, w = results['img'].shape[:2]
        if (w, h) == self.size:
            return results
        results['img'] = cv2.resize(results['img'], self.size, interpolation=cv2.INTER_LINEAR)
        for key in ('gt_seg', 'depth'):
            if key in results:
                results[key] = cv2.resize(results[key], self.size, interpolation=cv2.INTER_NEAREST)
        k = np.asarray(results['intrinsic'], np.float64).copy()
        k[0] *= self.size[0] / w
        k[1] *= self.size[1] / h
        results['intrinsic'] = k
        return results


@TRANSFORMS.register_module()
class SegRandomFlip:
    """Horizontal flip with probability ``prob`` (train only); cx mirrored in the intrinsics."""

    def __init__(self, prob: float = 0.5, seed: int = None):
        self.prob, self.rng = prob, np.random.default_rng(seed)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        if self.rng.random() >= self.prob:
            return results
        for key in ('img', 'gt_seg', 'depth'):
            if key in results:
                results[key] = np.ascontiguousarray(results[key][:, ::-1])
        k = np.asarray(results['intrinsic'], np.float64).copy()
        k[0, 2] = results['img'].shape[1] - k[0, 2]
        results['intrinsic'] = k
        return results


@TRANSFORMS.register_module()
class FormatSegSample:
    """Normalised ``img (3, H, W)``, ``gt_seg (H, W)`` long, ``depth``, ``intrinsic`` tensors and ``meta``."""

    def __init__(self, mean: Sequence[float] = (123.675, 116.28, 103.53),
                 std: Sequence[float] = (58.395, 57.12, 57.375)):
        self.mean = np.asarray(mean, np.float32)
        self.std = np.asarray(std, np.float32)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        img = (results['img'].astype(np.float32) - self.mean) / self.std
        out = dict(img=torch.from_numpy(img.transpose(2, 0, 1).copy()),
                   intrinsic=torch.as_tensor(np.asarray(results['intrinsic']), dtype=torch.float32))
        if 'gt_seg' in results:
            out['gt_seg'] = torch.from_numpy(results['gt_seg'].astype(np.int64))
        if 'depth' in results:
            out['depth'] = torch.from_numpy(results['depth'])
        out['meta'] = dict(sample_token=results.get('token'), scene_name=results.get('scene_name'),
                           subset=results.get('subset'), img_path=results.get('img_path'),
                           img_shape=tuple(results['img'].shape[:2]), ori_shape=results.get('ori_shape'),
                           n_invalid_depth=results.get('n_invalid_depth', 0))
        return out
