"""FormatSample: turn a results dict into a contract sample (tensors + ``meta``)."""
from __future__ import annotations

from typing import Any, Dict

import numpy as np
import torch

from bevstack.registry import TRANSFORMS

from ..errors import DataError

# contract key -> (dtype, trailing shape used when the sample has no objects)
_OBJECT_TENSORS = {
    'gt_boxes': (torch.float32, (9,)), 'gt_labels': (torch.int64, ()),
    'gt_attrs': (torch.int64, ()), 'gt_traj': (torch.float32, None),
    'gt_traj_mask': (torch.bool, None), 'gt_past': (torch.float32, None),
    'gt_past_mask': (torch.bool, None),
}


def _stack_images(results: Dict[str, Any]) -> torch.Tensor:
    shapes = {tuple(img.shape) for img in results['img']}
    if len(shapes) != 1:
        raise DataError(f"FormatSample: camera images of sample {results.get('token')} differ "
                        f'in shape {sorted(shapes)}; add ResizeCropFlipImage to the pipeline')
    height, width, chans = results['img'][0].shape
    out = np.empty((len(results['img']), chans, height, width), np.float32)  # (N_cam, 3, H, W)
    for i, img in enumerate(results['img']):
        out[i] = img.transpose(2, 0, 1)  # one strided copy per camera, no stacked temporary
    return torch.from_numpy(out)


def build_meta(results: Dict[str, Any]) -> Dict[str, Any]:
    """The contract's ``meta`` dict (plain Python values)."""
    img_shape = results.get('img_shape') or [(0, 0)]
    return dict(
        sample_token=results['token'], scene_token=results['scene_token'],
        timestamp=int(results['timestamp']), location=results['location'],
        ego2global=np.asarray(results['ego2global']).tolist(),
        img_shape=tuple(int(v) for v in img_shape[0]), cams=list(results['cam_names']),
        bev_aug=np.asarray(results.get('bev_aug', np.eye(4))).tolist(),
        instance_tokens=[str(t) for t in results.get('instance_tokens', [])],
        sample_idx=results.get('sample_idx'), frame_idx=results.get('frame_idx'),
        scene_name=results.get('scene_name'))


@TRANSFORMS.register_module()
class FormatSample:
    """Convert images, ``ego2img``, per-object targets and ``gt_map`` to tensors with the
    contract's dtypes and shapes (docs/architecture.md) and gather ``meta``."""

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        sample: Dict[str, Any] = {}
        if 'img' in results:
            sample['img'] = _stack_images(results)
        sample['ego2img'] = torch.as_tensor(np.asarray(results['ego2img']), dtype=torch.float32)
        for key, (dtype, tail) in _OBJECT_TENSORS.items():
            if key in results:
                arr = np.asarray(results[key])
                if arr.size == 0 and tail is not None:
                    arr = arr.reshape((0,) + tail)
                sample[key] = torch.as_tensor(arr, dtype=dtype)
        if 'gt_map' in results:
            sample['gt_map'] = torch.as_tensor(np.asarray(results['gt_map']), dtype=torch.uint8)
        if 'gt_depth' in results:  # (N_cam, H / ds, W / ds) metres, 0 = no LiDAR point (PointsToDepth)
            sample['gt_depth'] = torch.as_tensor(np.asarray(results['gt_depth']), dtype=torch.float32)
        sample['meta'] = build_meta(results)
        return sample
