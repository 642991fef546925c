"""PNG panels of a semantic + elevation BEV prediction beside its GT (tools/visualize.py): navigability
clusters (prediction | GT, a legend naming them) and max-ground elevation (prediction | GT, one colour
scale), forward up."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from bevstack.datasets.bev_labels.generate import CLUSTER_COLOURS

CLUSTER_RGB = CLUSTER_COLOURS / 255.0  # the label previews' colours
IGNORE_RGB = (0.0, 0.0, 0.0)


def cluster_rgb(labels: np.ndarray, ignore_index: int = 255) -> np.ndarray:
    """(H, W) cluster ids -> (H, W, 3) floats; ignored or unknown ids black."""
    labels = np.asarray(labels).astype(np.int64)
    known = (labels >= 0) & (labels < len(CLUSTER_RGB)) & (labels != ignore_index)
    out = np.empty(labels.shape + (3,))
    out[:] = IGNORE_RGB
    out[known] = CLUSTER_RGB[labels[known]]
    return out


def setup_bev_axis(ax, title: str, extent: Sequence[float]) -> None:
    """A BEV axis over ``extent`` (x_min, y_min, x_max, y_max): forward up, left on the left, metres."""
    x_min, y_min, x_max, y_max = extent
    ax.set_xlim(y_max, y_min)  # +y (left) on the left, +x (forward) up
    ax.set_ylim(x_min, x_max)
    ax.set_aspect('equal')
    ax.set_title(title, fontsize=9)
    ax.set_xlabel('y (m, left)')
    ax.set_ylabel('x (m, forward)')


def cluster_legend(fig, class_names: Optional[Sequence[str]]) -> None:
    """Colour patches naming each cluster (``class_names``, else 'cluster k') and the ignore black."""
    from matplotlib.patches import Patch
    names = list(class_names) if class_names else [f'cluster {k}' for k in range(len(CLUSTER_RGB))]
    handles = [Patch(color=CLUSTER_RGB[k], label=n) for k, n in enumerate(names[:len(CLUSTER_RGB)])]
    handles.append(Patch(color=IGNORE_RGB, label='ignore'))
    fig.legend(handles=handles, loc='outside lower left', ncols=len(handles), fontsize=8, frameon=False)


def draw_semelev(gt_sem, gt_elev, pred_sem, pred_elev, path: str, extent=(-10.0, -10.0, 10.0, 10.0),
                 z_range=(-3.0, 3.0), title: str = '', class_names: Optional[Sequence[str]] = None) -> None:
    """Write a 1 x 4 PNG: clusters (prediction | GT, named by ``class_names``), max ground (prediction | GT,
    NaN GT grey)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    gt_sem, pred_sem = np.asarray(gt_sem), np.asarray(pred_sem)
    gt_elev, pred_elev = np.asarray(gt_elev, np.float64), np.asarray(pred_elev, np.float64)
    valid = np.isfinite(gt_elev)
    mae = float(np.abs(pred_elev - gt_elev)[valid].mean()) if valid.any() else float('nan')
    labelled = gt_sem != 255
    acc = float((pred_sem[labelled] == gt_sem[labelled]).mean()) if labelled.any() else float('nan')
    x_min, y_min, x_max, y_max = extent
    im_ext = (y_min, y_max, x_min, x_max)
    fig, axes = plt.subplots(1, 4, figsize=(18, 5.4), layout='constrained')  # no label runs into a neighbour
    for ax, img, name in ((axes[0], cluster_rgb(pred_sem), f'clusters: prediction (cell acc {acc:.3f})'),
                          (axes[1], cluster_rgb(gt_sem), 'clusters: GT (black = ignore)')):
        ax.imshow(img, origin='lower', extent=im_ext, interpolation='nearest')
        setup_bev_axis(ax, name, extent)
    cmap = plt.get_cmap('viridis').with_extremes(bad=(0.7, 0.7, 0.7))
    for ax, img, name in ((axes[2], pred_elev, f'max ground: prediction (MAE {mae:.3f} m)'),
                          (axes[3], np.ma.masked_invalid(gt_elev), 'max ground: GT (grey = invalid)')):
        shown = ax.imshow(img, origin='lower', extent=im_ext, interpolation='nearest', cmap=cmap,
                          vmin=z_range[0], vmax=z_range[1])
        setup_bev_axis(ax, name, extent)
    fig.colorbar(shown, ax=axes[2:], fraction=0.03, label='m (from the camera height)')
    cluster_legend(fig, class_names)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.savefig(path, dpi=80)
    plt.close(fig)
