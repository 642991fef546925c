"""Time the camera ray casters on one synthetic frame: python tools/benchmark_parts.py raycast

Brute force (all pixels x boxes, float64), tiled (tiles x boxes, float32) and tiled with z-culled
buildings; CPU seconds for the six cameras of one key frame, median of 3.
"""
import argparse
import time

import numpy as np

from bevstack.constants import CAMERAS
from bevstack.geometry import make_transform, yaw_to_quat

from bevstack.datasets.synthetic.core import raycast
from bevstack.datasets.synthetic.core.rig import camera_calibration
from bevstack.datasets.synthetic.driving import render as R
from bevstack.datasets.synthetic.driving.scene import make_scene
from bevstack.datasets.synthetic.driving.town import build_town


def _setups(size):
    town = build_town('boston-seaport', 0)
    ego, tracks = make_scene(town, np.random.default_rng(0), 15.0, 50)
    boxes = np.concatenate([tracks.boxes_at(5.0), town.buildings])
    kinds = np.r_[tracks.cls, np.full(len(town.buildings), R.BUILDING)]
    xy, yaw, _ = ego.state_at(5.0)
    ego2global = make_transform([xy[0, 0], xy[0, 1], 0.0], yaw_to_quat(yaw[0]))
    out = []
    for cam in CAMERAS:
        cal = camera_calibration(cam, size)
        cam2global = ego2global @ cal['cam2ego']
        origin, rot = cam2global[:3, 3], cam2global[:3, :3]
        dirs = R.pixel_rays(cal['intrinsic'], *size) @ rot.T
        keep = R.cull_boxes(boxes, origin, rot, cal['intrinsic'], size, 120.0)
        keep = np.r_[keep[kinds[keep] != R.BUILDING], keep[kinds[keep] == R.BUILDING]]
        bounds = R.pixel_bounds(boxes[keep], origin, rot, cal['intrinsic'], size)
        out.append((origin, dirs, boxes[keep], bounds, int((kinds[keep] != R.BUILDING).sum()),
                    raycast.cast_ground(origin, dirs, R.MAX_GROUND)))
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--size', type=int, nargs=2, default=(352, 192), metavar=('W', 'H'), help='image size')
    size = tuple(parser.parse_args(argv).size)
    setups = _setups(size)
    grid = (size[1], size[0])
    variants = {
        'brute force': lambda s: raycast.cast_boxes(s[0], s[1], s[2]),
        'tiled': lambda s: raycast.cast_boxes_grid(s[0], s[1], grid, s[2], s[3]),
        'tiled + z-cull': lambda s: raycast.cast_boxes_grid(s[0], s[1], grid, s[2], s[3], n_exact=s[4],
                                                            t_init=s[5]),
    }
    for name, cast in variants.items():
        times = []
        for _ in range(3):
            start = time.process_time()
            for setup in setups:
                cast(setup)
            times.append(time.process_time() - start)
        print(f'{name:>15}: {np.median(times):.3f} s CPU for 6 cameras at {size[0]}x{size[1]}')


if __name__ == '__main__':
    main()
