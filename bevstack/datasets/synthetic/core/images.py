"""File conventions of the per-camera images beside the RGB JPEG (same stem, own folder):

  samples/<CH>/<stem>.jpg    RGB
  depth/<CH>/<stem>.png      uint16 z-depth along the camera axis in mm, floored; 0 = no return;
                             depths >= 65.535 m are written as 65535
  semantic/<CH>/<stem>.png   uint8 semantic id (the world's table of ids)
  instance/<CH>/<stem>.png   uint16 instance id (0 = terrain / sky)
  label/<CH>/<stem>.png      uint8 task label of a world (e.g. offroad: 0 bg, 1 road, 2 semi-road, 255 ignore)
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

AUX_KINDS = ('depth', 'semantic', 'instance', 'label')


def aux_name(fname: str, kind: str) -> str:
    """samples/CH/<stem>.jpg -> <kind>/CH/<stem>.png."""
    if kind not in AUX_KINDS:
        raise ValueError(f'image kind {kind!r}: expected one of {AUX_KINDS}')
    parts = Path(fname).parts
    return str(Path(kind, *parts[1:-1], Path(parts[-1]).stem + '.png'))


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres (0 = none) -> uint16 mm as written to depth PNGs."""
    return np.clip(np.asarray(depth_m) * 1000.0, 0, 65535).astype(np.uint16)


def write_png(path, img: np.ndarray) -> Path:
    """Write a PNG (uint8 or uint16, 1 or 3 channels), creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f'could not write {path}')
    return path


def read_depth_png(path) -> np.ndarray:
    """float32 metres (0 = no return) from a depth PNG."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileNotFoundError(f'depth PNG {path}: missing or unreadable')
    if img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError(f'depth PNG {path}: expected a single-channel uint16 image, got {img.dtype} {img.shape}')
    return img.astype(np.float32) / 1000.0
