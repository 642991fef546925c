"""Does anything but geometry give the off-road world's non-drivable patches away?  Per frame of
the non-drivable subset, the colour statistics of the *patch* pixels (road material, labelled
background: the road-textured mounds, steps and banks) against the road pixels *near* them (within
``radius_frac`` x image width), and how far the patch pixels lie off the road's ground plane.

``python tools/benchmark_parts.py drivable_appearance --world DIR``

Statistics (both masks eroded by ``erode`` px so no measure straddles the patch border): per RGB
channel the mean and the standard deviation, and a texture measure, the mean absolute 3x3
Laplacian of the grey image.  Per frame the patch value minus the road value; over frames the
mean weighted by the frame's patch pixel count.  Geometry: a least-squares plane through the road
pixels' camera-frame points (GT depth); the median |signed distance| of the patch pixels to it.
"""
from __future__ import annotations

import argparse
import json
import os
from typing import Dict, Iterable, Optional

import cv2
import numpy as np

ROAD_MATERIALS = (1, 2)  # semantic ids of dirt and gravel (datasets/synthetic/offroad/terrain.py)
BACKGROUND, ROAD = 0, 1


def masks(label: np.ndarray, semantic: np.ndarray, depth: np.ndarray, radius: int, erode: int = 1):
    """(patch, nearby road) boolean masks of one frame."""
    patch = (label == BACKGROUND) & np.isin(semantic, ROAD_MATERIALS) & (depth > 0)
    road = (label == ROAD) & (depth > 0)
    kernel = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
    near = cv2.dilate(patch.astype(np.uint8), np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)) > 0
    patch_in = cv2.erode(patch.astype(np.uint8), kernel) > 0
    road_in = cv2.erode(road.astype(np.uint8), kernel) > 0
    return patch_in, road_in & near


def _stats(rgb: np.ndarray, texture: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(7,): mean R G B, std R G B, mean |Laplacian| over the mask."""
    px = rgb[mask].astype(np.float64)
    return np.concatenate([px.mean(0), px.std(0), [texture[mask].mean()]])


def _plane_distance(depth: np.ndarray, intrinsic: np.ndarray, road: np.ndarray, patch: np.ndarray) -> float:
    """Median |distance| (m) of the patch pixels to the least-squares plane of the road pixels."""
    v, u = np.nonzero(road | patch)
    k_inv = np.linalg.inv(np.asarray(intrinsic, np.float64))
    pts = (np.stack([u + 0.5, v + 0.5, np.ones_like(u, dtype=np.float64)], 1) @ k_inv.T) * depth[v, u, None]
    on_road = road[v, u]
    centre = pts[on_road].mean(0)
    normal = np.linalg.svd(pts[on_road] - centre, full_matrices=False)[2][-1]  # total least squares
    return float(np.median(np.abs((pts[~on_road] - centre) @ normal)))


def appearance_gap(frames: Iterable[Dict[str, np.ndarray]], radius_frac: float = 0.05, erode: int = 1,
                   min_pixels: int = 30) -> Dict[str, float]:
    """Weighted mean over frames of (patch - nearby road) statistics; each frame is a dict with
    'rgb' (H, W, 3) uint8, 'label', 'semantic' (H, W) uint8, 'depth' (H, W) m and 'intrinsic' 3x3.
    Frames with fewer than ``min_pixels`` patch or road pixels are skipped."""
    diffs, rel, weights, dist = [], [], [], []
    for fr in frames:
        rgb, depth = fr['rgb'], fr['depth']
        radius = max(1, int(round(radius_frac * rgb.shape[1])))
        patch, road = masks(fr['label'], fr['semantic'], depth, radius, erode)
        if patch.sum() < min_pixels or road.sum() < min_pixels:
            continue
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        texture = np.abs(cv2.Laplacian(grey, cv2.CV_32F, ksize=1))
        sp, sr = _stats(rgb, texture, patch), _stats(rgb, texture, road)
        diffs.append(sp - sr)
        rel.append(sp[3:] / np.maximum(sr[3:], 1e-6) - 1.0)
        weights.append(float(patch.sum()))
        dist.append(_plane_distance(depth, fr['intrinsic'], road, patch))
    if not weights:
        raise ValueError('appearance_gap: no frame holds both patch and nearby road pixels '
                         f'(>= {min_pixels} each); use a non-drivable scene or a larger image')
    w = np.asarray(weights) / np.sum(weights)
    d, r = np.asarray(diffs), np.asarray(rel)
    mean_gap = w @ d
    return dict(frames=len(weights), patch_pixels=int(np.sum(weights)),
                mean_diff_rgb=[round(float(v), 3) for v in mean_gap[:3]],
                abs_mean_diff_rgb=[round(float(v), 3) for v in w @ np.abs(d[:, :3])],
                std_rel_diff_rgb=[round(float(v), 4) for v in w @ r[:, :3]],
                texture_rel_diff=round(float(w @ r[:, 3]), 4),
                patch_plane_distance_m=round(float(w @ np.asarray(dist)), 4))


def world_frames(world: str, subset: Optional[str] = 'nondrivable', splits=('mini_train', 'mini_val')):
    """The frames (dicts for :func:`appearance_gap`) of a generated off-road world's subset."""
    from bevstack.datasets.file_io import read_image, read_png, read_png16
    from bevstack.datasets.offroad_seg import load_records
    for split in splits:
        for rec in load_records(world, 'v1.0-mini', split):
            if subset is not None and rec['subset'] != subset:
                continue
            tok = rec['token']
            sem_path = rec['label_path'].replace('label/', 'semantic/', 1)
            yield dict(rgb=read_image(os.path.join(world, rec['img_path']), tok),
                       label=read_png(os.path.join(world, rec['label_path']), tok),
                       semantic=read_png(os.path.join(world, sem_path), tok),
                       depth=read_png16(os.path.join(world, rec['depth_path']), tok).astype(np.float64) / 1000.0,
                       intrinsic=rec['intrinsic'])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--world', required=True, help='an off-road world (tools/create_data.py ... --world offroad)')
    p.add_argument('--radius-frac', type=float, default=0.05, help='"nearby" road: within this x image width')
    args = p.parse_args(argv)
    print(json.dumps(appearance_gap(world_frames(args.world), radius_frac=args.radius_frac)))
    return 0
