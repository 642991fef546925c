"""PNG panels of an IndoorBEV prediction against its GT footprints (tools/visualize.py, the indoorbev demo):
the scan (colour: height) with the GT boxes, the GT footprint masks and the predicted (merged) masks coloured by
class, and a cell-wise comparison (both / GT only / prediction only), forward up, left on the left."""
from __future__ import annotations

from typing import Dict, Sequence

import numpy as np

from bevstack.evaluation.bev_mask import paint_by_score
from bevstack.geometry import box_corners

from .semelev_panels import setup_bev_axis

BOTH_RGB, GT_ONLY_RGB, PRED_ONLY_RGB = (0.2, 0.7, 0.2), (0.15, 0.35, 0.9), (0.9, 0.2, 0.15)


def label_rgb(index_map: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """(H, W) segment indices (-1 none) -> RGB by the segment's class (tab10), white background."""
    from matplotlib import colormaps
    colours = np.asarray(colormaps['tab10'].colors)
    rgb = np.ones(index_map.shape + (3,))
    seg = index_map >= 0
    rgb[seg] = colours[np.asarray(labels, np.int64)[index_map[seg]] % len(colours)]
    return rgb


def compare_rgb(gt_any: np.ndarray, pred_any: np.ndarray) -> np.ndarray:
    """(H, W) bool footprint cells of GT and prediction -> RGB: both green, GT only blue, prediction only red."""
    rgb = np.ones(gt_any.shape + (3,))
    rgb[gt_any & pred_any] = BOTH_RGB
    rgb[gt_any & ~pred_any] = GT_ONLY_RGB
    rgb[~gt_any & pred_any] = PRED_ONLY_RGB
    return rgb


def draw_indoorbev(points: np.ndarray, gt_masks: np.ndarray, gt_labels: np.ndarray, gt_boxes: np.ndarray,
                   pred: Dict[str, np.ndarray], path: str, point_cloud_range: Sequence[float],
                   classes: Sequence[str] = (), title: str = '') -> str:
    """Write a 1 x 4 PNG to ``path``: scan + GT boxes, GT footprints, predicted footprints, comparison.
    ``pred`` holds ``panoptic`` (H, W) indices into ``labels`` (-1 none), or ``masks`` and ``scores``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch
    x0, y0, _, x1, y1, _ = point_cloud_range
    ext, imshow_ext = (x0, y0, x1, y1), (y0, y1, x0, x1)  # rows along +x, columns along +y
    gt_masks, gt_labels = np.asarray(gt_masks, bool), np.asarray(gt_labels, np.int64)
    gt_map = paint_by_score(gt_masks, np.ones(len(gt_masks)))
    labels = np.asarray(pred.get('labels', np.zeros(0)), np.int64)
    pan = pred.get('panoptic')
    pan = paint_by_score(pred['masks'], pred['scores']) if pan is None else np.asarray(pan, np.int64)
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.8))
    pts = np.asarray(points)
    if len(pts):
        axes[0].scatter(pts[:, 1], pts[:, 0], s=0.3, c=pts[:, 2], cmap='viridis')
    for c in box_corners(np.asarray(gt_boxes, np.float64).reshape(-1, 9))[:, [0, 1, 2, 3, 0], :2]:
        axes[0].plot(c[:, 1], c[:, 0], color='k', lw=0.7)
    axes[1].imshow(label_rgb(gt_map, gt_labels), origin='lower', extent=imshow_ext, interpolation='nearest')
    axes[2].imshow(label_rgb(pan, labels), origin='lower', extent=imshow_ext, interpolation='nearest')
    axes[3].imshow(compare_rgb(gt_map >= 0, pan >= 0), origin='lower', extent=imshow_ext, interpolation='nearest')
    titles = (f'scan ({len(pts)} points, colour: z) + GT boxes', f'GT footprints ({len(gt_labels)})',
              f'prediction ({int((np.unique(pan) >= 0).sum())} segments)', 'footprint cells: prediction vs GT')
    for ax, t in zip(axes, titles):
        setup_bev_axis(ax, t, ext)
    axes[3].legend(handles=[Patch(color=BOTH_RGB, label='both'), Patch(color=GT_ONLY_RGB, label='GT only'),
                            Patch(color=PRED_ONLY_RGB, label='prediction only')], loc='lower right', fontsize=7)
    present = sorted(set(gt_labels.tolist()) | set(labels.tolist()))
    if classes and present:
        from matplotlib import colormaps
        colours = colormaps['tab10'].colors
        axes[2].legend(handles=[Patch(color=colours[c % 10], label=classes[c]) for c in present if c < len(classes)],
                       loc='lower right', fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
