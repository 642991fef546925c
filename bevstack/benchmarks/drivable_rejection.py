"""How much the depth-based rejection changes road IoU on an off-road world, independent of a
trained model: a *texture oracle* labels every road-material pixel road (what a purely semantic
segmenter would say on road-textured mounds, steps and banks) and the rejection runs on GT depth.

``python tools/benchmark_parts.py drivable_rejection --world DIR [--h 0.1] [--h-per-metre 0.01]``
"""
from __future__ import annotations

import argparse
import json
import os

import cv2
import numpy as np

ROAD_MATERIALS = (1, 2)  # semantic ids of dirt and gravel (datasets/synthetic/offroad)


def oracle_gain(world: str, splits=('mini_train', 'mini_val'), **rejection) -> dict:
    from bevstack.datasets.offroad_seg import load_records
    from bevstack.datasets.transforms.drivable import read_depth
    from bevstack.evaluation import DrivableSegMetric
    from bevstack.postprocess import DepthPlaneRejection
    rej, metric = DepthPlaneRejection(**rejection), DrivableSegMetric()
    for split in splits:
        for rec in load_records(world, 'v1.0-mini', split):
            lab = cv2.imread(os.path.join(world, rec['label_path']), cv2.IMREAD_UNCHANGED)
            sem = cv2.imread(os.path.join(world, rec['label_path'].replace('label/', 'semantic/', 1)),
                             cv2.IMREAD_UNCHANGED)
            depth = read_depth(os.path.join(world, rec['depth_path']), rec['token'], lab.shape)
            pred = np.where(np.isin(sem, ROAD_MATERIALS), 1, 0)
            pred[lab == 2] = 2
            metric.add(pred, lab, rec['subset'])
            metric.add(rej(pred, depth, rec['intrinsic'])['labels'], lab, rec['subset'], '_rejection')
    res = metric.compute()
    get = lambda k: res.get(f'drivable/IoU_road_{k}', float('nan'))  # noqa: E731
    return dict(rejection, nondrivable=get('nondrivable'), nondrivable_rejection=get('nondrivable_rejection'),
                flat=get('flat'), flat_rejection=get('flat_rejection'),
                gain_nondrivable=get('nondrivable_rejection') - get('nondrivable'),
                cost_flat=get('flat') - get('flat_rejection'))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--world', required=True, help='an off-road world (tools/create_data.py ... --world offroad)')
    p.add_argument('--h', type=float, nargs='+', default=[0.1], help='h_threshold values (m)')
    p.add_argument('--h-per-metre', type=float, nargs='+', default=[0.0, 0.01])
    args = p.parse_args(argv)
    for h in args.h:
        for hpm in args.h_per_metre:
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                              for k, v in oracle_gain(args.world, h_threshold=h, h_per_metre=hpm).items()}))
    return 0
