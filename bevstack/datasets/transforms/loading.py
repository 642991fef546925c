"""Load the multi-view camera images of a sample (RGB, uint8) through the checked reader."""
from __future__ import annotations

import os
from typing import Any, Dict

from bevstack.registry import TRANSFORMS

from ..file_io import read_image

__all__ = ['LoadMultiViewImages', 'read_image']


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
