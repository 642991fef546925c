"""``python tools/demo.py --task indoorbev`` (issue 26): indoor world -> train the tiny IndoorBEV config ->
test -> PNGs (scan, GT and predicted footprints) -> verdict on the learning floor.

Floors (issue 26 section 5): AP50 >= 0.5, PQ >= 0.4, on the irregular classes the masks beat the
predicted boxes' footprints by >= 0.05 IoU, the whole demo <= 20 min on a 2-core AVX2-only host.
"""
from __future__ import annotations

import os
import time
from typing import Callable, Dict, List, Sequence, Tuple

from .report import demo_dirs, finish, judge, make_world, read_metrics, train_then_test

CONFIG = 'configs/indoorbev/indoorbev_tiny_synthetic.py'
WORK_DIR = 'work_dirs/demo_indoorbev'
WORLD = ('--rooms', '10', '--scans-per-room', '10', '--seed', '0')  # 8 mini_train rooms, 2 mini_val
MINUTES = 20.0
KEYS = ('indoorbev/AP50', 'indoorbev/AP75', 'indoorbev/mIoU', 'indoorbev/PQ', 'indoorbev/SQ', 'indoorbev/RQ',
        'indoorbev/mIoU_irregular_mask', 'indoorbev/mIoU_irregular_boxfootprint')


def verdict(metrics: Dict[str, float], minutes: float) -> Tuple[List[str], bool]:
    """Lines of the verdict and whether every floor is met."""
    get = metrics.get
    mask, box = get('indoorbev/mIoU_irregular_mask'), get('indoorbev/mIoU_irregular_boxfootprint')
    checks = [
        ('mask AP50 (val)', get('indoorbev/AP50'), '>= 0.50', lambda v: v >= 0.5),
        ('PQ (val)', get('indoorbev/PQ'), '>= 0.40', lambda v: v >= 0.4),
        ('irregular classes: mask - box-footprint IoU', None if mask is None or box is None else mask - box,
         '>= +0.05', lambda v: v >= 0.05),
        ('demo minutes', minutes, f'<= {MINUTES:.0f}', lambda v: v <= MINUTES),
    ]
    return judge(checks, width=44)


def render_pngs(cfg_path: str, ckpt: str, out_dir: str, n: int = 3) -> List[str]:
    """Per val sample: the scan with GT boxes, the GT footprints, the predicted (merged) masks and the cell-wise
    comparison (``bevstack.postprocess.indoorbev_panels``, as tools/visualize.py draws them)."""
    from bevstack.config import Config
    from bevstack.engine import build_dataset, build_model, load_checkpoint, load_model_weights
    from bevstack.engine.build import register_builtins
    from bevstack.postprocess.indoorbev_panels import draw_indoorbev
    register_builtins()
    cfg = Config.fromfile(cfg_path)
    model = build_model(cfg.model).eval()
    load_model_weights(model, load_checkpoint(ckpt), strict=True, source=ckpt)
    dataset = build_dataset(cfg.data, 'test')
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for idx in range(min(n, len(dataset))):
        sample = dataset.collate_fn([dataset[idx]])
        pred = {k: v.numpy() for k, v in model(sample, mode='predict')[0].items()
                if k in ('panoptic', 'labels', 'masks', 'scores')}
        paths.append(draw_indoorbev(sample['points'][0].numpy(), sample['gt_masks'][0].numpy(),
                                    sample['gt_labels'][0].numpy(), sample['gt_boxes'][0].numpy(), pred,
                                    os.path.join(out_dir, f'indoorbev_{idx:02d}.png'), cfg.pc_range,
                                    classes=dataset.CLASSES))
    return paths


def run_demo(run: Callable[[Sequence[str], str], float], py: str, root: str, work_dir: str = WORK_DIR,
             cfg_options: Sequence[str] = ()) -> int:
    """The steps, each through ``run(cmd, log)`` (tools/demo.py's tee-and-stop runner)."""
    start = time.time()
    work, world, log = demo_dirs(root, work_dir)
    times = {}
    make_world(run, py, world, log, ('--world', 'indoor') + WORLD, times)
    opts = ['--cfg-options', f'data_root={world}'] + list(cfg_options)
    ckpt, trained_cfg, test_dir = train_then_test(run, py, work, log, CONFIG, opts, times)
    t0 = time.time()
    render_pngs(trained_cfg, ckpt, os.path.join(work, 'vis'))
    times['pngs'] = time.time() - t0
    metrics = read_metrics(test_dir)
    minutes = (time.time() - start) / 60
    lines, ok = verdict(metrics, minutes)
    return finish('indoorbev', work, minutes, times, metrics, KEYS, lines, ok, 'did it learn? (synthetic val rooms)',
                  'per-class table in demo_log.txt, vis/*.png, test/metrics.json')
