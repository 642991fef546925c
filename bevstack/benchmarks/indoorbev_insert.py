"""Cost of ObjectInsert in the IndoorBEV train pipeline: python tools/benchmark_parts.py indoorbev_insert

A small indoor world (ROOMS x SCANS, 20k-point scans) and its mini_train object database; per train scan the
tiny config's train pipeline without and with ObjectInsert (the ``_insert`` config), the same seed for both,
alternating, REPS times. One JSON line: median ms per sample of each, their ratio, objects pasted per scan
and GT instances per sample after rasterising.
"""
import argparse
import json
import os
import time

import numpy as np

from bevstack.cli import load_config
from bevstack.datasets.create_object_db import create_object_database
from bevstack.datasets.synthetic.indoor import generate_indoor_world
from bevstack.engine.build import build_dataset, register_builtins

CONFIGS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
                       'configs', 'indoorbev')


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--root', default='work_dirs/bench_indoorbev_insert/world', help='world (made when absent)')
    p.add_argument('--rooms', type=int, default=4)
    p.add_argument('--scans', type=int, default=3, help='scans per room')
    p.add_argument('--reps', type=int, default=5)
    args = p.parse_args(argv)
    register_builtins()
    if not os.path.isdir(os.path.join(args.root, 'v1.0-mini')):
        generate_indoor_world(args.root, version='v1.0-mini', scenes=args.rooms, samples_per_scene=args.scans, seed=0,
                              n_points=20000, progress=False)
    create_object_database(args.root, split='mini_train', progress=False)
    opts = [f'data_root={args.root}']
    plain = build_dataset(load_config(os.path.join(CONFIGS, 'indoorbev_tiny_synthetic.py'), opts).data, 'train')
    ins = build_dataset(load_config(os.path.join(CONFIGS, 'indoorbev_tiny_synthetic_insert.py'), opts).data, 'train')
    t_plain, t_ins, pasted, g_plain, g_ins = [], [], [], [], []
    for rep in range(args.reps):
        for i in range(len(plain)):
            for ds, times, sizes in ((plain, t_plain, g_plain), (ins, t_ins, g_ins)):
                np.random.seed(rep * 1000 + i)
                start = time.perf_counter()
                sample = ds[i]
                times.append(time.perf_counter() - start)
                sizes.append(len(sample['gt_labels']))
            pasted.append(sample['meta']['objects_inserted'])
    out = dict(scans=len(plain), reps=args.reps, plain_ms_median=1e3 * float(np.median(t_plain)),
               insert_ms_median=1e3 * float(np.median(t_ins)), ratio=float(np.median(t_ins) / np.median(t_plain)),
               objects_inserted_mean=float(np.mean(pasted)), gt_instances_plain=float(np.mean(g_plain)),
               gt_instances_insert=float(np.mean(g_ins)))
    print(json.dumps(out))
    return 0
