"""Load the multi-view camera images of a sample with cv2 (RGB, uint8)."""
from __future__ import annotations

import os
from typing import Any, Dict

import cv2
import numpy as np

from bevstack.registry import TRANSFORMS

from ..errors import SampleLoadError


def read_image(path: str, sample_token: str, expected_hw=None) -> np.ndarray:
    """Read one image as (H, W, 3) uint8 RGB; a missing, corrupt or wrongly sized file raises
    :class:`SampleLoadError` naming the file and the sample token."""
    if not os.path.isfile(path):
        raise SampleLoadError(f'image file {path} of sample {sample_token} does not exist; '
                              f'check the dataroot or rebuild the data', sample_token, path)
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise SampleLoadError(f'image file {path} of sample {sample_token} is corrupt or not an '
                              f'image cv2 can decode; re-download or regenerate it',
                              sample_token, path)
    if expected_hw is not None and tuple(img.shape[:2]) != tuple(expected_hw):
        raise SampleLoadError(f'image file {path} of sample {sample_token} is {img.shape[1]}x'
                              f'{img.shape[0]} but the info cache says {expected_hw[1]}x'
                              f'{expected_hw[0]}; the file was replaced or the cache is stale',
                              sample_token, path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@TRANSFORMS.register_module()
class LoadMultiViewImages:
    """Read ``results['cams'][name]['data_path']`` (relative to ``data_root``) for each camera in
    ``results['cam_names']`` -> ``img`` (list of (H, W, 3) uint8 RGB) and ``img_shape``."""

    def __init__(self, check_size: bool = True):
        self.check_size = check_size

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        token = results.get('token', '?')
        imgs = []
        for name in results['cam_names']:
            cam = results['cams'][name]
            path = os.path.join(results.get('data_root', ''), cam['data_path'])
            expected = (cam['height'], cam['width']) if self.check_size else None
            imgs.append(read_image(path, token, expected))
        results['img'] = imgs
        results['ori_shape'] = [im.shape[:2] for im in imgs]
        results['img_shape'] = [im.shape[:2] for im in imgs]
        return results

    def __repr__(self) -> str:
        return f'LoadMultiViewImages(check_size={self.check_size})'
