"""ClipDataset: a key frame plus the previous key frames of its scene, for temporal models.

For key frame t the history is the up-to-``num_history`` previous key frames reached by walking
the info cache's ``prev`` links (so a clip never leaves its scene) whose age is within
``history_seconds`` (plus half a 2 Hz step of slack, ``temporal_encoder.history_window_us``).
Every frame runs the same pipeline with the same random draws (the RNG state is replayed), so
image and BEV augmentation are identical across the clip.  Extra sample keys (oldest first,
missing frames at the front, zero-filled):

| key | shape | meaning |
|---|---|---|
| ``hist_img`` | (k, N_cam, 3, H, W) float32 | history images (absent when the pipeline loads none) |
| ``hist_ego2img`` | (k, N_cam, 4, 4) float32 | their ``ego2img`` |
| ``hist_ego2global`` / ``hist_bev_aug`` | (k, 4, 4) float64 | their ego pose and BEV augmentation |
| ``hist_valid`` | (k,) bool | the frame exists |

``meta['hist_sample_tokens']`` lists the history tokens ('' for missing).
"""
from __future__ import annotations

import random
from typing import Any, Dict, List, Optional

import numpy as np
import torch
from torch.utils.data import Dataset

from bevstack.registry import DATASETS

from .collate import collate
from .errors import DataError

__all__ = ['ClipDataset', 'collate_clips', 'CLIP_STACKED_KEYS']

CLIP_STACKED_KEYS = ('hist_img', 'hist_ego2img', 'hist_ego2global', 'hist_bev_aug', 'hist_valid')


def _window_us(history_seconds: float) -> int:
    # the same rule as the streaming cache (bevstack.models.temporal.history_window_us)
    return int(round((float(history_seconds) + 0.25) * 1e6))


def collate_clips(samples: List[Dict[str, Any]]) -> Dict[str, Any]:
    """The contract's ``collate`` plus the stacked ``hist_*`` keys (B, k, ...)."""
    batch = collate(samples)
    for key in CLIP_STACKED_KEYS:
        if key in samples[0]:
            batch[key] = torch.stack([s[key] for s in samples])
    return batch


@DATASETS.register_module()
class ClipDataset(Dataset):
    """Wrap a key-frame dataset (``dataset=dict(...)``, or its kwargs directly with ``inner_type``)."""

    collate_fn = staticmethod(collate_clips)

    def __init__(self, dataset: Optional[Any] = None, num_history: int = 4, history_seconds: float = 2.0,
                 inner_type: str = 'NuScenesDataset', **dataset_kwargs):
        if dataset is None:
            dataset = dict(type=inner_type, **dataset_kwargs)
        elif dataset_kwargs:
            raise ValueError(f'ClipDataset: pass the inner dataset either as dataset=dict(...) or as '
                             f'keyword arguments, not both (extra: {sorted(dataset_kwargs)})')
        self.dataset = DATASETS.build(dataset) if isinstance(dataset, dict) else dataset
        if getattr(self.dataset, 'skip_bad_samples', False):
            raise ValueError('ClipDataset: skip_bad_samples=True is refused: a skipped frame would '
                             'silently change the clip; fix or drop the bad sample instead')
        if num_history < 1:
            raise ValueError(f'ClipDataset: num_history must be >= 1, got {num_history}')
        self.num_history, self.history_seconds = int(num_history), float(history_seconds)
        self.history = self._build_history(self.dataset.infos)

    def _build_history(self, infos: List[dict]) -> List[List[int]]:
        """Per key frame the dataset indices of its history, oldest first (walks ``prev``)."""
        index = {rec['token']: i for i, rec in enumerate(infos)}
        window = _window_us(self.history_seconds)
        out = []
        for rec in infos:
            chain, cur = [], rec
            while len(chain) < self.num_history and cur.get('prev'):
                j = index.get(cur['prev'])
                if j is None:  # the previous frame is not in this split
                    break
                prev = infos[j]
                if prev['scene_token'] != rec['scene_token']:
                    raise DataError(f"info cache: sample {cur['token']} links prev={prev['token']} of "
                                    f"another scene ({prev['scene_token']} != {rec['scene_token']}); "
                                    f'rebuild the info cache (tools/create_data.py)')
                if int(rec['timestamp']) - int(prev['timestamp']) > window:
                    break
                chain.append(j)
                cur = prev
            out.append(chain[::-1])
        return out

    def __len__(self) -> int:
        return len(self.dataset)

    def __getattr__(self, name: str):
        if name == 'dataset':  # during unpickling
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def _load(self, idx: int) -> Dict[str, Any]:
        ds = self.dataset
        if hasattr(ds, 'pipeline') and hasattr(ds, 'get_results'):
            return ds.pipeline(ds.get_results(idx))
        return ds[idx]

    def __getitem__(self, idx: int) -> Dict[str, Any]:
        start = (random.getstate(), np.random.get_state())
        sample = self._load(idx)
        after = (random.getstate(), np.random.get_state())
        history = []
        try:
            for j in self.history[idx]:
                random.setstate(start[0])  # the same draws -> the same augmentation
                np.random.set_state(start[1])
                history.append(self._load(j))
        finally:
            random.setstate(after[0])
            np.random.set_state(after[1])
        return self._attach(sample, history)

    def _attach(self, sample: Dict[str, Any], history: List[Dict[str, Any]]) -> Dict[str, Any]:
        pad = self.num_history - len(history)
        eye = torch.eye(4, dtype=torch.float64)
        mats = lambda key: [torch.as_tensor(h['meta'][key], dtype=torch.float64) for h in history]  # noqa: E731
        sample['hist_ego2global'] = torch.stack([eye] * pad + mats('ego2global'))
        sample['hist_bev_aug'] = torch.stack([eye] * pad + mats('bev_aug'))
        sample['hist_valid'] = torch.tensor([False] * pad + [True] * len(history))
        sample['hist_ego2img'] = torch.stack([torch.zeros_like(sample['ego2img'])] * pad
                                             + [h['ego2img'] for h in history])
        if 'img' in sample:
            shapes = {tuple(h['img'].shape) for h in history} - {tuple(sample['img'].shape)}
            if shapes:
                raise DataError(f"ClipDataset: history images of {sample['meta']['sample_token']} have shapes "
                                f"{sorted(shapes)} != {tuple(sample['img'].shape)}; resize in the pipeline")
            sample['hist_img'] = torch.stack([torch.zeros_like(sample['img'])] * pad + [h['img'] for h in history])
        sample['meta']['hist_sample_tokens'] = [''] * pad + [h['meta']['sample_token'] for h in history]
        return sample

    def __repr__(self) -> str:
        return (f'ClipDataset({self.dataset!r}, num_history={self.num_history}, '
                f'history_seconds={self.history_seconds})')
