"""The per-cell train-median elevation map: the reference predictor of issue 24's MAE floor (the
model's MAE must be <= 0.6x this map's), computed once over a split's BEV labels and cached beside them."""
from __future__ import annotations

import hashlib
import os
import warnings
from typing import Sequence

import numpy as np

from ..errors import DataError
from .params import params_path

CACHE_NAME = 'median_elevation_{split}.npz'


def _digest(tokens: Sequence[str]) -> str:
    return hashlib.sha1('\n'.join(sorted(tokens)).encode()).hexdigest()


def median_elevation(label_paths: Sequence[str]) -> np.ndarray:
    """(H, W) per-cell median of ``elev_max_ground`` over the label files (NaN ignored); cells never
    valid in any file get the median of every valid train cell, so the map predicts everywhere."""
    if not label_paths:
        raise DataError('median_elevation: no label file given (is the train split empty?)')
    stack = []
    for path in label_paths:
        if not os.path.isfile(path):
            raise DataError(f'median_elevation: {path} does not exist; run tools/create_bev_labels.py')
        with np.load(path) as data:
            stack.append(data['elev_max_ground'].astype(np.float32))
    shapes = {s.shape for s in stack}
    if len(shapes) != 1:
        raise DataError(f'median_elevation: label grids differ in shape {sorted(shapes)}; regenerate the labels')
    stack = np.stack(stack)
    valid = np.isfinite(stack)
    if not valid.any():
        raise DataError(f'median_elevation: no valid max-ground cell in {len(stack)} label files')
    seen = valid.any(0)
    out = np.full(stack.shape[1:], np.median(stack[valid]), np.float32)
    out[seen] = np.nanmedian(stack[:, seen], axis=0)
    return out


def cached_median_elevation(label_dir: str, tokens: Sequence[str], split: str = 'train') -> np.ndarray:
    """``median_elevation`` of ``<label_dir>/<token>.npz``, cached as ``<label_dir>/median_elevation_<split>.npz``;
    the cache is reused while it was made from the same tokens and is newer than the labels' params.json."""
    cache = os.path.join(label_dir, CACHE_NAME.format(split=split))
    digest = _digest(tokens)
    params = params_path(label_dir)
    fresh = os.path.isfile(cache) and (not os.path.isfile(params) or os.path.getmtime(cache) >= os.path.getmtime(params))
    if fresh:
        with np.load(cache) as data:
            if str(data['tokens_sha1']) == digest:
                return data['median'].copy()
    out = median_elevation([os.path.join(label_dir, f'{t}.npz') for t in tokens])
    tmp = f'{cache}.{os.getpid()}.tmp.npz'
    try:
        np.savez(tmp, median=out, tokens_sha1=np.array(digest), frames=np.array(len(tokens)))
        os.replace(tmp, cache)
    except OSError as err:  # a read-only label folder: the map is still returned, only not kept
        warnings.warn(f'median_elevation: cannot write the cache {cache} ({err}); it is recomputed next time')
    return out
