"""Depth + semantic images -> labelled points: the class map (raw id -> navigability cluster),
reading the per-camera PNGs with checks, and the pinhole back-projection
X = (u - cx) d / fx, Y = (v - cy) d / fy, Z = d at pixel centres (u, v = column, row + 0.5)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..file_io import decode_image, read_bytes
from .columns import IGNORE

UNMAPPED = ('error', 'ignore')
N_RAW = 1 << 16  # raw ids of uint8 or uint16 semantic PNGs


class ClassMap:
    """raw id -> cluster index lookup from a class_map.json ({'clusters': [...], 'raw': {id: {'cluster'}}});
    a null cluster (e.g. the sky) maps to 255."""

    def __init__(self, record: dict, source: str = 'class map'):
        try:
            self.clusters = tuple(record['clusters'])
            raw = {int(k): v['cluster'] for k, v in record['raw'].items()}
        except (KeyError, TypeError, ValueError) as err:
            raise DataError(f'{source}: expected {{"clusters": [...], "raw": {{"<id>": {{"cluster": name|null}}}}}} '
                            f'({err!r})') from err
        unknown = sorted({c for c in raw.values() if c is not None and c not in self.clusters})
        if unknown:
            raise DataError(f'{source}: clusters {unknown} of "raw" are not in "clusters" {list(self.clusters)}')
        bad = sorted(k for k in raw if not 0 <= k < N_RAW)
        if bad:
            raise DataError(f'{source}: raw ids {bad} outside [0, {N_RAW}) (semantic PNGs are uint8 or uint16)')
        self.lut = np.full(N_RAW, IGNORE, np.uint8)
        self.known = np.zeros(N_RAW, bool)
        for k, c in raw.items():
            self.known[k] = True
            if c is not None:
                self.lut[k] = self.clusters.index(c)
        self.source = source

    @classmethod
    def load(cls, path) -> 'ClassMap':
        path = Path(path)
        if not path.is_file():
            raise DataError(f'class map {path}: not found; pass --class-map FILE (the robot world writes '
                            'DATAROOT/class_map.json)')
        return cls(json.loads(path.read_text()), str(path))


def read_image(path: Path, kind: str, token: str, shape: tuple) -> np.ndarray:
    """A single-channel PNG (uint16 depth or uint8 semantic) whose size must match the RGB's (H, W)."""
    if not Path(path).is_file():
        raise DataError(f'sample {token}: {kind} image {path} is missing or unreadable')
    img = decode_image(read_bytes(str(path), token, kind), str(path), token, cv2.IMREAD_UNCHANGED)  # cut files fail
    if img.shape[:2] != tuple(shape):
        raise DataError(f'sample {token}: {kind} image {path} is {img.shape[1]}x{img.shape[0]} but its RGB is '
                        f'{shape[1]}x{shape[0]}; regenerate the world or the {kind} images')
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise DataError(f'sample {token}: {kind} image {path} is {img.dtype} {img.shape}, expected a single-channel uint8 / uint16 PNG')
    return img


def backproject(depth: np.ndarray, intrinsic: np.ndarray, cam2global: np.ndarray):
    """depth (H, W) float metres -> global points (P, 3) of the valid pixels, the valid mask (H, W)
    (depth > 0 and finite; the rest is invalid and counted by the caller)."""
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    v, u = np.nonzero(valid)
    d = depth[v, u].astype(np.float64)
    fx, fy, cx, cy = intrinsic[0, 0], intrinsic[1, 1], intrinsic[0, 2], intrinsic[1, 2]
    cam = np.stack([(u + 0.5 - cx) * d / fx, (v + 0.5 - cy) * d / fy, d], 1)
    return cam @ cam2global[:3, :3].T + cam2global[:3, 3], valid
