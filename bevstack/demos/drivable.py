"""``python tools/demo.py --task drivable`` (issue 25): off-road world -> train SegFormer-B0 ->
test with and without the depth-based rejection -> overlays -> verdict on the learning floor.

Floors (issue 25 section 5): road IoU >= 0.70; the rejection adds >= 5 IoU points on the
non-drivable subset and costs <= 0.5 on the flat one; the whole demo <= 15 min on 2 cores.
"""
from __future__ import annotations

import json
import os
import time
from typing import Callable, Dict, List, Sequence, Tuple

from .report import demo_dirs, finish, judge, make_world, read_metrics, train_then_test

CONFIG = 'configs/drivable/segformer_b0_offroad_synthetic_tiny.py'
WORK_DIR = 'work_dirs/demo_drivable'
WORLD = ('--scenes', '10', '--samples-per-scene', '12', '--image-size', '256x192', '--seed', '0')
MINUTES = 15.0
KEYS = ('drivable/IoU_road', 'drivable/F1_road', 'drivable/IoU_road_nondrivable',
        'drivable/IoU_road_nondrivable_rejection', 'drivable/IoU_road_flat', 'drivable/IoU_road_flat_rejection')


def verdict(metrics: Dict[str, float], minutes: float) -> Tuple[List[str], bool]:
    """Lines of the verdict and whether every floor is met."""
    get = metrics.get
    nd, nd_rej = get('drivable/IoU_road_nondrivable'), get('drivable/IoU_road_nondrivable_rejection')
    fl, fl_rej = get('drivable/IoU_road_flat'), get('drivable/IoU_road_flat_rejection')
    checks = [
        ('road IoU (val)', get('drivable/IoU_road'), '>= 0.70', lambda v: v >= 0.70),
        ('rejection gain, non-drivable subset', None if nd is None or nd_rej is None else nd_rej - nd,
         '>= +0.05', lambda v: v >= 0.05),
        ('rejection cost, flat subset', None if fl is None or fl_rej is None else fl - fl_rej,
         '<= 0.005', lambda v: v <= 0.005),
        ('demo minutes', minutes, f'<= {MINUTES:.0f}', lambda v: v <= MINUTES),
    ]
    return judge(checks)


def intrinsics_args(world: str) -> List[str]:
    """``--intrinsics FX FY CX CY`` of the world's left camera (calibrated_sensor table)."""
    with open(os.path.join(world, 'v1.0-mini', 'calibrated_sensor.json')) as f:
        k = next(c['camera_intrinsic'] for c in json.load(f) if c['camera_intrinsic'])
    return ['--intrinsics'] + [str(v) for v in (k[0][0], k[1][1], k[0][2], k[1][2])]


def val_image_dir(world: str, out: str, n: int = 4) -> str:
    """A folder with the first ``n`` val-split left images linked (what a user's frames folder is)."""
    from bevstack.datasets.offroad_seg import load_records
    os.makedirs(out, exist_ok=True)
    for rec in load_records(world, 'v1.0-mini', 'mini_val')[:n]:
        dst = os.path.join(out, os.path.basename(rec['img_path']))
        if not os.path.exists(dst):
            os.symlink(os.path.join(world, rec['img_path']), dst)
    return out


def run_demo(run: Callable[[Sequence[str], str], float], py: str, root: str, work_dir: str = WORK_DIR,
             cfg_options: Sequence[str] = ()) -> int:
    """The steps, each through ``run(cmd, log)`` (tools/demo.py's tee-and-stop runner)."""
    start = time.time()
    work, world, log = demo_dirs(root, work_dir)
    times = {}
    make_world(run, py, world, log, ('--world', 'offroad', '--stereo') + WORLD, times)
    opts = ['--cfg-options', f'data_root={world}'] + list(cfg_options)
    ckpt, trained_cfg, test_dir = train_then_test(run, py, work, log, CONFIG, opts, times)
    frames = val_image_dir(world, os.path.join(work, 'frames'))
    sample_depth = os.path.join(world, 'depth', 'CAM_STEREO_LEFT')
    times['overlays'] = run([py, 'tools/drivable_demo.py', trained_cfg, ckpt, '--input', frames, '--out',
                             os.path.join(work, 'overlays'), '--depth-dir', sample_depth]
                            + intrinsics_args(world), log)
    metrics = read_metrics(test_dir)
    minutes = (time.time() - start) / 60
    lines, ok = verdict(metrics, minutes)
    return finish('drivable', work, minutes, times, metrics, KEYS, lines, ok,
                  'did it learn, and does the rejection help? (synthetic val split)',
                  'Table II in demo_log.txt, overlays/, test/metrics.json')
