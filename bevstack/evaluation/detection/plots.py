"""PNG of the precision-recall curves (one panel per threshold) from a DetectionResult."""
from __future__ import annotations

from .core import DetectionResult


def plot_pr_curves(result: DetectionResult, path: str) -> str:
    """Write the per-class PR curves at every matching threshold to ``path`` (needs curves)."""
    if not result.curves:
        raise ValueError('plot_pr_curves needs a result computed with keep_curves=True')
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ths = result.protocol.dist_ths
    fig, axes = plt.subplots(1, len(ths), figsize=(4.2 * len(ths), 4), sharey=True)
    for ax, th in zip(axes, ths):
        for c in result.protocol.class_names:
            cur = result.curves[(c, th)]
            ax.plot(cur.recall, cur.precision, label=f'{c} {result.label_aps[c][th]:.2f}')
        ax.axvline(result.protocol.min_recall, ls=':', c='grey')
        ax.axhline(result.protocol.min_precision, ls=':', c='grey')
        ax.set(title=f'match < {th} m', xlabel='recall', xlim=(0, 1), ylim=(0, 1.02))
        ax.legend(fontsize=6, loc='upper right')
    axes[0].set_ylabel('precision')
    fig.suptitle(f'mAP {result.mean_ap:.4f}  NDS {result.nd_score:.4f}')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
