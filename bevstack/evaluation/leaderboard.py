"""The leaderboard printout (paper Tables I-III) from a flat metrics dict."""
from __future__ import annotations

from typing import Dict

from bevstack.constants import DETECTION_CLASSES, MAP_CLASSES

_MAP_TITLES = {'divider': 'Divider', 'ped_crossing': 'Ped Cross', 'boundary': 'Boundary'}


def _fmt(v) -> str:
    return '   n/a' if v is None or v != v else f'{v:6.4f}'


def _table(title, header, rows) -> str:
    widths = [max(len(h), 6) for h in header]
    lines = [title, '  '.join(h.rjust(w) for h, w in zip(header, widths))]
    lines += ['  '.join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    return '\n'.join(lines)


def format_leaderboard(metrics: Dict[str, float]) -> str:
    """Tables I (detection), II (map IoU) and III (motion) for whichever tasks are present."""
    out = []
    if 'det/NDS' in metrics:
        head = ['mAP', 'NDS', 'mATE', 'mASE', 'mAOE', 'mAVE', 'mAAE']
        row = [_fmt(metrics.get(f'det/{k}')) for k in head]
        out.append(_table('Table I: 3D detection (nuScenes)', head, [row]))
        cls_head = [c[:10] for c in DETECTION_CLASSES]
        out.append(_table('  per-class AP', cls_head,
                          [[_fmt(metrics.get(f'det/AP/{c}')) for c in DETECTION_CLASSES]]))
    if 'map/mIoU' in metrics:
        head = [_MAP_TITLES.get(c, c) for c in MAP_CLASSES] + ['mIoU']
        row = [_fmt(metrics.get(f'map/IoU/{c}')) for c in MAP_CLASSES] + [_fmt(metrics['map/mIoU'])]
        out.append(_table('Table II: BEV map segmentation IoU', head, [row]))
    if 'motion/minADE' in metrics:
        head = ['group', 'minADE', 'minFDE', 'MR', 'EPA', 'ADE(0-motion)', 'off-road']
        rows = []
        for g in ('car', 'pedestrian'):
            if f'motion/{g}/minADE' in metrics:
                rows.append([g] + [_fmt(metrics.get(f'motion/{g}/{k}'))
                                   for k in ('minADE', 'minFDE', 'MR', 'EPA', 'minADE_zero_motion',
                                             'off_road_rate')])
        out.append(_table('Table III: motion forecasting', head, rows))
    if 'semelev/frames_in' in metrics:
        out.append(_semelev_table(metrics))
    return '\n\n'.join(out) if out else '(no leaderboard metrics)'


def _semelev_table(metrics: Dict[str, float]) -> str:
    """Seed 000 Table II: rows in train / not in train; frames, mIoU, FWIoU, MAE (and the train-median MAE)."""
    keys = ['mIoU', 'FWIoU', 'MAE']
    header = ['test frames', 'frames', 'mIoU', 'FWIoU', 'MAE (m)']
    if any(k.startswith('semelev/MAE_median_baseline_') for k in metrics):
        keys.append('MAE_median_baseline')
        header.append('MAE median (m)')
    rows = [[name, str(int(metrics.get(f'semelev/frames_{r}', 0)))] + [_fmt(metrics.get(f'semelev/{k}_{r}')) for k in keys]
            for r, name in (('in', 'in train'), ('out', 'not in train'))]
    return _table('Semantic + elevation BEV (seed 000 Table II)', header, rows)
