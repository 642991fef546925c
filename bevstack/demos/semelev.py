"""``python tools/demo.py --task semelev`` (issue 24): robot world -> BEV labels -> train the tiny
PointBeV-style config -> test (seed 000 Table II) -> PNGs -> verdict on the learning floor.

Floors (issue 24 section 6): in-distribution mIoU >= 0.30 and max-ground MAE <= 0.6x the per-cell
train-median map's, the whole demo <= 20 min on a 2-core AVX2 host; the not-in-train row is reported.
"""
from __future__ import annotations

import os
import time
from typing import Callable, Dict, List, Sequence, Tuple

from .report import demo_dirs, finish, judge, make_world, read_metrics, train_then_test

CONFIG = 'configs/semelev/pointbev_semelev_r18_synthetic_tiny.py'
WORK_DIR = 'work_dirs/demo_semelev'
WORLD = ('--environments', 'industrial', 'urban', 'natural', '--scenes', '2', '--samples-per-scene', '12',
         '--image-size', '160x120', '--seed', '0')
MINUTES = 20.0
MIOU_FLOOR, MAE_RATIO = 0.30, 0.6
KNOWN_GAP = ('docs/semelev.md "Not built yet / not met" and docs/experiments/semelev_elevation.md '
             '(where the error is, what was tried)')
KEYS = tuple(f'semelev/{k}_{row}' for row in ('in', 'out')
             for k in ('frames', 'mIoU', 'FWIoU', 'MAE', 'MAE_median_baseline'))


def _ratio(metrics: Dict[str, float], row: str):
    mae, base = metrics.get(f'semelev/MAE_{row}'), metrics.get(f'semelev/MAE_median_baseline_{row}')
    return None if mae is None or not base else mae / base


def verdict(metrics: Dict[str, float], minutes: float) -> Tuple[List[str], bool]:
    """Lines of the verdict and whether every floor is met (the not-in-train row is shown, not judged)."""
    ratio_in = _ratio(metrics, 'in')
    checks = [
        ('mIoU, in train', metrics.get('semelev/mIoU_in'), f'>= {MIOU_FLOOR}', lambda v: v >= MIOU_FLOOR),
        ('MAE / train-median MAE, in train', ratio_in, f'<= {MAE_RATIO}', lambda v: v <= MAE_RATIO),
        ('demo minutes', minutes, f'<= {MINUTES:.0f}', lambda v: v <= MINUTES),
    ]
    lines, ok = judge(checks, width=36)
    for name, value in (('mIoU, not in train', metrics.get('semelev/mIoU_out')),
                        ('MAE / train-median MAE, not in train', _ratio(metrics, 'out'))):
        lines.append(f'  {name:36s} {"n/a" if value is None else f"{value:.4f}":>8}  (reported)')
    if ratio_in is not None and ratio_in > MAE_RATIO:
        lines.append(f'  the MAE floor is still open in issue 24: {KNOWN_GAP}')
    return lines, ok


def run_demo(run: Callable[[Sequence[str], str], float], py: str, root: str, work_dir: str = WORK_DIR,
             cfg_options: Sequence[str] = ()) -> int:
    """The steps, each through ``run(cmd, log)`` (tools/demo.py's tee-and-stop runner)."""
    start = time.time()
    from bevstack.datasets.bev_labels import LABEL_DIR
    from bevstack.datasets.bev_labels.params import params_path
    work, world, log = demo_dirs(root, work_dir)
    times = {}
    make_world(run, py, world, log, ('--world', 'robot') + WORLD, times)
    if not os.path.isfile(params_path(os.path.join(world, LABEL_DIR))):  # labels made before: reused
        times['labels'] = run([py, 'tools/create_bev_labels.py', '--dataroot', world, '--version', 'v1.0-mini'], log)
    # val_interval=0: no val pass while training (the verdict is on the test split, scored next)
    opts = ['--cfg-options', f'data_root={world}', 'val_interval=0'] + list(cfg_options)
    ckpt, trained_cfg, test_dir = train_then_test(run, py, work, log, CONFIG, opts, times)
    times['visualize'] = run([py, 'tools/visualize.py', trained_cfg, ckpt, '--split', 'test', '--samples', '0', '-1',
                              '--out-dir', os.path.join(work, 'vis')], log)
    metrics = read_metrics(test_dir)
    minutes = (time.time() - start) / 60
    lines, ok = verdict(metrics, minutes)
    return finish('semelev', work, minutes, times, metrics, KEYS, lines, ok,
                  'did it learn? (robot world test split, seed 000 Table II rows)',
                  'Table II in demo_log.txt, vis/, test/metrics.json')
