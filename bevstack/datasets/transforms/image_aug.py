"""Image augmentations of the multi-view images: resize/crop/flip (keeping ``ego2img`` exact),
photometric distortion and normalisation."""
from __future__ import annotations

import random
from typing import Any, Dict, Sequence, Tuple

import cv2
import numpy as np

from bevstack.geometry import image_affine_ego2img
from bevstack.registry import TRANSFORMS


def rand_uniform(lo: float, hi: float) -> float:
    # python's `random` is reseeded per DataLoader worker by torch (numpy's global RNG is not)
    return lo if lo == hi else random.uniform(lo, hi)


def resize_crop_flip_matrix(out_hw, scale: float, crop_xy, flip: bool,
                            rotation: float = 0.0) -> np.ndarray:
    """3x3 pixel affine (integer coordinates = pixel centres): scale, crop at ``crop_xy`` of the
    scaled image, rotate about the output centre, then mirror left-right if ``flip``."""
    out_h, out_w = out_hw
    scale_m = np.diag([scale, scale, 1.0])
    crop_m = np.array([[1.0, 0, -crop_xy[0]], [0, 1.0, -crop_xy[1]], [0, 0, 1.0]])
    cx, cy = (out_w - 1) / 2, (out_h - 1) / 2
    cos, sin = np.cos(rotation), np.sin(rotation)
    rot_m = np.array([[cos, -sin, cx - cos * cx + sin * cy],
                      [sin, cos, cy - sin * cx - cos * cy], [0, 0, 1.0]])
    flip_m = np.array([[-1.0, 0, out_w - 1], [0, 1.0, 0], [0, 0, 1.0]]) if flip else np.eye(3)
    return flip_m @ rot_m @ crop_m @ scale_m


@TRANSFORMS.register_module()
class ResizeCropFlipImage:
    """Resize each image by ``scale_range`` x the scale that covers ``final_size`` (H, W), crop to
    ``final_size`` (``crop_x_range``/``crop_y_range`` place the window: 0 = left/top,
    1 = right/bottom), rotate and flip; ``ego2img`` is composed with the same pixel affine.

    One warp per image (cv2.warpAffine); the draws are shared by all cameras unless
    ``per_camera``.  Defaults are deterministic (test-time): keep the bottom, centred.
    """

    def __init__(self, final_size: Tuple[int, int], scale_range=(1.0, 1.0),
                 crop_x_range=(0.5, 0.5), crop_y_range=(1.0, 1.0), rot_range=(0.0, 0.0),
                 flip_prob: float = 0.0, per_camera: bool = False):
        self.final_size = (int(final_size[0]), int(final_size[1]))
        self.scale_range, self.rot_range = tuple(scale_range), tuple(rot_range)
        self.crop_x_range, self.crop_y_range = tuple(crop_x_range), tuple(crop_y_range)
        self.flip_prob, self.per_camera = float(flip_prob), per_camera

    def _draw(self) -> Dict[str, Any]:
        return dict(scale=rand_uniform(*self.scale_range), cx=rand_uniform(*self.crop_x_range),
                    cy=rand_uniform(*self.crop_y_range), rot=rand_uniform(*self.rot_range),
                    flip=random.random() < self.flip_prob)

    def _matrix(self, src_hw, draw) -> np.ndarray:
        out_h, out_w = self.final_size
        scale = max(out_h / src_hw[0], out_w / src_hw[1]) * draw['scale']
        spare_w, spare_h = src_hw[1] * scale - out_w, src_hw[0] * scale - out_h
        crop_xy = (spare_w * draw['cx'], spare_h * draw['cy'])
        return resize_crop_flip_matrix(self.final_size, scale, crop_xy, draw['flip'],
                                       draw['rot'])

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        shared = self._draw()
        out_h, out_w = self.final_size
        imgs, mats, aug = [], [], []
        for img in results['img']:
            draw = self._draw() if self.per_camera else shared
            mat = self._matrix(img.shape[:2], draw)
            if img.shape[:2] == (out_h, out_w) and np.allclose(mat, np.eye(3), atol=1e-9):
                imgs.append(img)  # identity (e.g. full-resolution test time): no resampling
            else:
                imgs.append(cv2.warpAffine(img, mat[:2], (out_w, out_h), flags=cv2.INTER_LINEAR,
                                           borderMode=cv2.BORDER_CONSTANT, borderValue=0))
            mats.append(mat)
            aug.append(dict(draw, matrix=mat.tolist()))
        mats = np.stack(mats)  # (N_cam, 3, 3)
        results['img'] = imgs
        results['ego2img'] = image_affine_ego2img(results['ego2img'], mats)
        results['img_shape'] = [self.final_size] * len(imgs)
        results['img_aug'] = aug
        return results

    def __repr__(self) -> str:
        return (f'ResizeCropFlipImage(final_size={self.final_size}, scale_range='
                f'{self.scale_range}, rot_range={self.rot_range}, flip_prob={self.flip_prob})')


@TRANSFORMS.register_module()
class PhotometricDistortion:
    """Random brightness, contrast, saturation and hue per camera (each with ``prob``), as in
    mmdet's PhotoMetricDistortion; images become float32 RGB in [0, 255]."""

    def __init__(self, brightness_delta: float = 32, contrast_range=(0.5, 1.5),
                 saturation_range=(0.5, 1.5), hue_delta: float = 18, prob: float = 0.5):
        self.brightness_delta, self.hue_delta = brightness_delta, hue_delta
        self.contrast_range, self.saturation_range = contrast_range, saturation_range
        self.prob = prob

    def _maybe(self) -> bool:
        return random.random() < self.prob

    def distort(self, img: np.ndarray) -> np.ndarray:
        img = img.astype(np.float32)
        if self._maybe():
            img = img + rand_uniform(-self.brightness_delta, self.brightness_delta)
        if self._maybe():
            img = img * rand_uniform(*self.contrast_range)
        sat, hue = self._maybe(), self._maybe()
        if sat or hue:
            hsv = cv2.cvtColor(np.clip(img, 0, 255) / 255.0, cv2.COLOR_RGB2HSV)  # H in [0, 360)
            if sat:
                hsv[..., 1] = np.clip(hsv[..., 1] * rand_uniform(*self.saturation_range), 0, 1)
            if hue:
                hsv[..., 0] = (hsv[..., 0] + 2 * rand_uniform(-self.hue_delta, self.hue_delta)) % 360
            img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB) * 255.0
        return np.clip(img, 0, 255).astype(np.float32)

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        results['img'] = [self.distort(img) for img in results['img']]
        return results


@TRANSFORMS.register_module()
class NormalizeImages:
    """(img - mean) / std per RGB channel -> float32 (defaults: ImageNet statistics, 0-255)."""

    def __init__(self, mean: Sequence[float] = (123.675, 116.28, 103.53),
                 std: Sequence[float] = (58.395, 57.12, 57.375)):
        self.mean = np.asarray(mean, dtype=np.float32)
        self.std = np.asarray(std, dtype=np.float32)
        if self.mean.shape != (3,) or self.std.shape != (3,) or np.any(self.std <= 0):
            raise ValueError(f'NormalizeImages: mean and std need 3 values (std > 0), got '
                             f'mean={list(mean)}, std={list(std)}')

    def normalize(self, img: np.ndarray) -> np.ndarray:
        # cv2's per-channel scalar arithmetic works in place of numpy's (H, W, 3) broadcast temporaries
        out = cv2.subtract(img.astype(np.float32), tuple(self.mean.tolist()) + (0.0,))
        return cv2.multiply(out, tuple((1.0 / self.std).tolist()) + (0.0,))

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        results['img'] = [self.normalize(img) for img in results['img']]
        results['img_norm'] = dict(mean=self.mean.tolist(), std=self.std.tolist())
        return results
