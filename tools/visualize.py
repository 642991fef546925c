"""PNG pictures of predictions against the ground truth (look at these before trusting numbers).

``python tools/visualize.py CONFIG CHECKPOINT [--samples 0 5 9] [--split val] [--out-dir DIR]``
writes per sample ``<token>_bev.png`` (boxes with velocity arrows, map segmentation vs GT,
trajectories: all modes, the best thick, vs GT futures) and ``<token>_cams.png`` (the six images
with projected GT and predicted boxes); for a semantic + elevation config (samples with ``gt_sem``)
``<token>_semelev.png`` (navigability clusters and max ground, prediction beside GT); for an IndoorBEV config
(samples with ``gt_masks``) ``<token>_footprints.png`` (the scan with GT boxes, GT and predicted BEV footprint
masks by class, and a cell-wise prediction-vs-GT panel).
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import matplotlib  # noqa: E402

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402
from bevstack.constants import CAMERAS, MAP_CLASSES  # noqa: E402
from bevstack.errors import ConfigValueError  # noqa: E402
from bevstack.engine import (build_dataset, build_model, default_device,  # noqa: E402
                             load_checkpoint, load_model_weights)
from bevstack.engine.build import register_builtins  # noqa: E402
from bevstack.engine.data import collate_for  # noqa: E402
from bevstack.engine.evaluator import to_cpu, to_device  # noqa: E402
from bevstack.geometry import box_corners, project_points  # noqa: E402
from bevstack.postprocess.indoorbev_panels import draw_indoorbev  # noqa: E402
from bevstack.postprocess.semelev_panels import draw_semelev, setup_bev_axis  # noqa: E402

GT_COLOR, PRED_COLOR = '#2ca02c', '#d62728'
MAP_COLORS = np.array([[1.0, 0.6, 0.0], [0.1, 0.5, 1.0], [0.6, 0.6, 0.6]])  # divider, ped, boundary
BOTTOM = [0, 1, 2, 3, 0]  # box_corners order: the bottom face, closed


def _np(x):
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def keep_confident(pred, thr):
    keep = _np(pred.get('scores', np.zeros(0))) >= thr
    return {k: _np(v)[keep] for k, v in pred.items()
            if k in ('boxes', 'scores', 'labels', 'trajs', 'traj_scores')}


def _draw_boxes_bev(ax, boxes, color, label):
    if len(boxes) == 0:
        return
    corners = box_corners(boxes)[:, BOTTOM, :2]  # (N, 5, 2)
    for i, c in enumerate(corners):
        ax.plot(c[:, 1], c[:, 0], color=color, lw=1, label=label if i == 0 else None)
    ax.quiver(boxes[:, 1], boxes[:, 0], boxes[:, 8], boxes[:, 7], color=color, angles='xy',
              scale_units='xy', scale=1, width=0.004)


def _map_rgb(masks):  # (N_map, Hm, Wm) in {0,1} -> (Hm, Wm, 3)
    rgb = np.ones(masks.shape[1:] + (3,))
    for cls in range(masks.shape[0]):
        rgb[masks[cls] > 0.5] = MAP_COLORS[cls % len(MAP_COLORS)]
    return rgb


def draw_bev(sample, pred, path, map_range, score_thr, det_range=50.0):
    """Three panels: detection, map (prediction | GT), motion."""
    fig, axes = plt.subplots(1, 4, figsize=(20, 6))
    gt_boxes = _np(sample['gt_boxes'])
    conf = keep_confident(pred, score_thr)
    ext = (-det_range, -det_range, det_range, det_range)
    _draw_boxes_bev(axes[0], gt_boxes, GT_COLOR, 'GT')
    _draw_boxes_bev(axes[0], conf.get('boxes', np.zeros((0, 9))), PRED_COLOR, f'pred >= {score_thr}')
    setup_bev_axis(axes[0], 'boxes + velocity (m/s x 1 s)', ext)
    axes[0].legend(loc='upper right', fontsize=7)
    x_min, y_min, x_max, y_max = map_range
    imshow_ext = (y_min, y_max, x_min, x_max)
    for ax, masks, title in ((axes[1], pred.get('map_probs'), 'map prediction (p > 0.5)'),
                             (axes[2], sample.get('gt_map'), 'map GT')):
        if masks is not None:
            ax.imshow(_map_rgb(_np(masks).astype(np.float32)), origin='lower', extent=imshow_ext)
        setup_bev_axis(ax, title + ': ' + ', '.join(MAP_CLASSES), map_range)
    _draw_trajectories(axes[3], sample, conf)
    setup_bev_axis(axes[3], 'futures: GT (green), modes (red, best thick)', ext)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _draw_trajectories(ax, sample, conf):
    boxes = _np(sample['gt_boxes'])
    if 'gt_traj' in sample and len(boxes):
        traj, mask = _np(sample['gt_traj']), _np(sample['gt_traj_mask']).astype(bool)
        for b, t, m in zip(boxes, traj, mask):
            pts = b[None, :2] + np.concatenate([np.zeros((1, 2)), t[m]])
            ax.plot(pts[:, 1], pts[:, 0], color=GT_COLOR, lw=1.5)
    if 'trajs' not in conf:
        return
    for b, modes, probs in zip(conf['boxes'], conf['trajs'], conf['traj_scores']):
        best = int(np.argmax(probs))
        for k, t in enumerate(modes):
            pts = b[None, :2] + np.concatenate([np.zeros((1, 2)), t])
            ax.plot(pts[:, 1], pts[:, 0], color=PRED_COLOR, lw=2.0 if k == best else 0.5,
                    alpha=1.0 if k == best else 0.5)


def _display_image(img):  # (3, H, W) normalised -> (H, W, 3) in [0, 1] for display
    img = _np(img).transpose(1, 2, 0).astype(np.float64)
    lo, hi = np.percentile(img, 1), np.percentile(img, 99)
    return np.clip((img - lo) / max(hi - lo, 1e-6), 0, 1)


def _draw_boxes_cam(ax, boxes, ego2img, shape, color):
    if len(boxes) == 0:
        return
    corners = box_corners(boxes)  # (N, 8, 3)
    uv, depth = project_points(ego2img, corners.reshape(-1, 3))
    uv, depth = uv.reshape(-1, 8, 2), depth.reshape(-1, 8)
    h, w = shape
    inside = (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
    visible = (depth > 0.5).all(1) & inside.any(1)
    edges = [0, 1, 2, 3, 0, 4, 5, 6, 7, 4, 5, 1, 2, 6, 7, 3]
    for box_uv in uv[visible]:
        ax.plot(box_uv[edges, 0], box_uv[edges, 1], color=color, lw=0.8)


def draw_cameras(sample, pred, path, score_thr):
    imgs, ego2img = _np(sample['img']), _np(sample['ego2img']).astype(np.float64)
    n = imgs.shape[0]
    fig, axes = plt.subplots(2, (n + 1) // 2, figsize=(4.5 * ((n + 1) // 2), 5.5))
    conf = keep_confident(pred, score_thr)
    names = list(sample.get('meta', {}).get('cams', CAMERAS))
    for i, ax in enumerate(np.ravel(axes)):
        ax.axis('off')
        if i >= n:
            continue
        ax.imshow(_display_image(imgs[i]))
        shape = imgs.shape[-2:]
        _draw_boxes_cam(ax, _np(sample['gt_boxes']), ego2img[i], shape, GT_COLOR)
        _draw_boxes_cam(ax, conf.get('boxes', np.zeros((0, 9))), ego2img[i], shape, PRED_COLOR)
        ax.set_xlim(0, shape[1])
        ax.set_ylim(shape[0], 0)
        ax.set_title(names[i] if i < len(names) else f'camera {i}', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def map_range_of(cfg):
    heads = (cfg.get('model') or {}).get('heads') or {}
    return tuple((heads.get('map') or {}).get('map_range', (-30.0, -15.0, 30.0, 15.0)))


def draw_semelev_sample(sample, pred, path, cfg, classes=()):
    """Clusters (named by the dataset's ``CLASSES``) and max ground beside their GT (seed 000), over the
    config's ``pc_range``."""
    pc = cfg.get('pc_range') or (-10.0, -10.0, -3.0, 10.0, 10.0, 3.0)
    meta = sample.get('meta', {})
    row = 'in train' if meta.get('in_train') else 'not in train'
    draw_semelev(_np(sample['gt_sem']), _np(sample['gt_elev']), _np(pred['sem_labels']), _np(pred['elev']), path,
                 extent=(pc[0], pc[1], pc[3], pc[4]), title=f"{meta.get('environment', '')} ({row})",
                 class_names=classes)


def draw_footprints_sample(sample, pred, path, cfg, classes):
    """IndoorBEV: GT vs predicted BEV footprint masks over the config's ``pc_range``."""
    pc = cfg.get('pc_range') or (-5.12, -5.12, -0.35, 5.12, 5.12, 2.0)
    draw_indoorbev(_np(sample['points']), _np(sample['gt_masks']), _np(sample['gt_labels']), _np(sample['gt_boxes']),
                   {k: _np(v) for k, v in pred.items() if k in ('panoptic', 'labels', 'masks', 'scores')}, path, pc,
                   classes=tuple(classes), title=str(sample.get('meta', {}).get('sample_token', '')))


def drawers_for(sample, pred, cfg, dataset, score_thr):
    """(kind, draw(path)) pairs for one sample: IndoorBEV footprints, semantic + elevation, or driving."""
    classes = getattr(dataset, 'CLASSES', ())
    if 'gt_masks' in sample:
        return (('footprints', lambda pth: draw_footprints_sample(sample, pred, pth, cfg, classes)),)
    if 'gt_sem' in sample:
        return (('semelev', lambda pth: draw_semelev_sample(sample, pred, pth, cfg, classes)),)
    return (('bev', lambda pth: draw_bev(sample, pred, pth, map_range_of(cfg), score_thr)),
            ('cams', lambda pth: draw_cameras(sample, pred, pth, score_thr)))


@tool_main
def main(argv=None) -> int:
    register_builtins()
    p = argparse.ArgumentParser(
        description='Draw predictions vs GT as PNG files.', formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=epilog('python tools/visualize.py work_dirs/x/config.py work_dirs/x/latest.pth --samples 0 5 --split val'))
    p.add_argument('config', help='the config the checkpoint was trained with (.py)')
    p.add_argument('checkpoint', help='checkpoint file (.pth), e.g. WORK_DIR/latest.pth')
    p.add_argument('--samples', type=int, nargs='+', default=[0], help='dataset indices')
    p.add_argument('--split', default='val', help="which data.<split> to draw (default: 'val')")
    p.add_argument('--out-dir', default=None, help='default: work_dirs/<config name>/vis')
    p.add_argument('--score-thr', type=float, default=0.3, help='draw predicted boxes above this score (0.3)')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='override config keys, e.g. data.val.data_root=data/synthetic')
    add_debug_flag(p)
    args = p.parse_args(argv)
    cfg = load_config(args.config, args.cfg_options)
    name = os.path.splitext(os.path.basename(args.config))[0]
    out_dir = args.out_dir or os.path.join('work_dirs', name, 'vis')
    os.makedirs(out_dir, exist_ok=True)
    device = default_device()
    model = build_model(cfg.model).to(device).eval()
    load_model_weights(model, load_checkpoint(args.checkpoint, device), source=args.checkpoint)
    dataset = build_dataset(cfg.data, args.split)
    collate = collate_for(dataset)
    for idx in args.samples:
        if not -len(dataset) <= idx < len(dataset):
            raise ConfigValueError(f'--samples {idx}: data.{args.split} has {len(dataset)} samples')
        idx %= len(dataset)
        sample = dataset[idx]
        with torch.no_grad():
            pred = to_cpu(model(to_device(collate([sample]), device), mode='predict'))[0]
        token = str(sample.get('meta', {}).get('sample_token', idx))
        for kind, fn in drawers_for(sample, pred, cfg, dataset, args.score_thr):
            path = os.path.join(out_dir, f'{idx:04d}_{token[:12]}_{kind}.png')
            fn(path)
            print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    run(main)
