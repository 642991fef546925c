"""PNG overlay of a drivable-region result: road / semi-road tint, rejected pixels, the simplified
polygon, obstacle hulls and the pixel-space spline."""
from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

TINT = {1: (40, 200, 40), 2: (230, 210, 40)}   # road green, semi-road yellow (RGB)
REJECTED = (220, 40, 40)


def draw_drivable(rgb: np.ndarray, labels: np.ndarray, contour: dict,
                  rejected: Optional[np.ndarray] = None, alpha: float = 0.45) -> np.ndarray:
    """(H, W, 3) uint8 RGB with the labels tinted and the contour result drawn on top."""
    out = rgb.astype(np.float32).copy()
    for cls, color in TINT.items():
        sel = labels == cls
        out[sel] = (1 - alpha) * out[sel] + alpha * np.asarray(color, np.float32)
    if rejected is not None:
        out[rejected] = (1 - alpha) * out[rejected] + alpha * np.asarray(REJECTED, np.float32)
    out = np.ascontiguousarray(out.clip(0, 255).astype(np.uint8))
    if len(contour.get('polygon', ())) >= 2:
        cv2.polylines(out, [contour['polygon'].round().astype(np.int32)], True, (40, 90, 255), 2)
    for hull in contour.get('obstacles', ()):
        cv2.polylines(out, [hull.round().astype(np.int32)], True, (255, 0, 255), 2)
    spline = contour.get('spline_px')
    if spline is not None:
        cv2.polylines(out, [spline.round().astype(np.int32)], True, (255, 255, 255), 1)
    return out
