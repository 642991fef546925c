"""Drivable-region overlays for a folder of images: ``python tools/drivable_demo.py CONFIG CKPT
--input DIR --out DIR [--depth-dir DIR --intrinsics FX FY CX CY]``.

Each image is segmented (road / semi-road / background) at the config's ``img_wh``; with depth
(16-bit PNGs in mm, same stem) and intrinsics the depth-based rejection runs too. Writes
``OUT/<stem>.png`` (mask, rejected pixels red, polygon blue, obstacle hulls magenta, spline white)
and ``OUT/summary.json`` (per image: drivable fraction, plane found, polygon / spline status).
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402
from bevstack.engine import build_model, load_checkpoint, load_model_weights  # noqa: E402
from bevstack.engine.build import register_builtins  # noqa: E402
from bevstack.errors import UsageError  # noqa: E402
from bevstack.postprocess import DrivableContour  # noqa: E402
from bevstack.postprocess.overlay import draw_drivable  # noqa: E402

EXTS = ('.jpg', '.jpeg', '.png')
MEAN, STD = np.array([123.675, 116.28, 103.53]), np.array([58.395, 57.12, 57.375])


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                epilog=epilog('python tools/drivable_demo.py configs/drivable/segformer_b0_offroad_synthetic_tiny.py '
                                              'work_dirs/demo_drivable/latest.pth --input frames/ --out overlays/'))
    p.add_argument('config', help='a drivable-region config (configs/drivable/...py)')
    p.add_argument('checkpoint', help='its trained checkpoint (tools/train.py)')
    p.add_argument('--input', required=True, help='folder of RGB images (jpg / png)')
    p.add_argument('--out', required=True, help='folder for the overlay PNGs')
    p.add_argument('--depth-dir', help='folder of 16-bit depth PNGs in mm with the images\' stems')
    p.add_argument('--intrinsics', type=float, nargs=4, metavar=('FX', 'FY', 'CX', 'CY'),
                   help='pinhole intrinsics of the input images (needed with --depth-dir)')
    p.add_argument('--limit', type=int, default=None, help='process at most N images')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='override config keys, e.g. img_wh=[640,480]')
    add_debug_flag(p)
    return p.parse_args(argv)


def _intrinsic(args, scale_x: float, scale_y: float):
    fx, fy, cx, cy = args.intrinsics
    return np.array([[fx * scale_x, 0, cx * scale_x], [0, fy * scale_y, cy * scale_y], [0, 0, 1.0]])


def process(model, path: str, args, size, contour: DrivableContour) -> dict:
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f'{path}: not an image cv2 can read')
    h0, w0 = bgr.shape[:2]
    rgb = cv2.resize(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size, interpolation=cv2.INTER_LINEAR)
    img = torch.from_numpy(((rgb - MEAN) / STD).transpose(2, 0, 1)).float()[None]
    with torch.no_grad():
        labels = model({'img': img}, mode='tensor').argmax(1)[0].numpy()
    stem = os.path.splitext(os.path.basename(path))[0]
    info = dict(image=path, plane_found=False)
    final, rejected, plane = labels, None, (None, None)
    if args.depth_dir and model.rejection is not None:
        dpath = os.path.join(args.depth_dir, stem + '.png')
        depth = cv2.imread(dpath, cv2.IMREAD_UNCHANGED)
        if depth is None:
            raise ValueError(f'{dpath}: the depth PNG of {path} is missing (same stem, 16-bit mm)')
        depth = cv2.resize(depth.astype(np.float32) / 1000.0, size, interpolation=cv2.INTER_NEAREST)
        k = _intrinsic(args, size[0] / w0, size[1] / h0)
        out = model.rejection(labels, depth, k, sample=path)
        final, plane = out['labels'], (out['normal'], out['offset'])
        rejected = (labels != final)
        info.update(plane_found=out['plane_found'], rejected_px=int(rejected.sum()))
    res = contour(np.isin(final, (1, 2)))
    res['spline_px'] = res['spline']  # no plane given: the spline stays in pixels for drawing
    cv2.imwrite(os.path.join(args.out, stem + '.png'),
                cv2.cvtColor(draw_drivable(rgb, final, res, rejected), cv2.COLOR_RGB2BGR))
    info.update(drivable_fraction=float(np.isin(final, (1, 2)).mean()), polygon_vertices=len(res['polygon']),
                obstacles=len(res['obstacles']), spline_skipped=bool(res['spline_skipped']))
    return info


@tool_main
def main(argv=None) -> int:
    register_builtins()
    args = parse_args(argv)
    if args.depth_dir and not args.intrinsics:
        raise UsageError('--depth-dir needs --intrinsics FX FY CX CY of the input images')
    if not os.path.isdir(args.input):
        raise UsageError(f'--input {args.input} is not a folder')
    paths = sorted(os.path.join(args.input, f) for f in os.listdir(args.input) if f.lower().endswith(EXTS))
    if not paths:
        raise UsageError(f'--input {args.input} holds no {"/".join(EXTS)} image')
    cfg = load_config(args.config, args.cfg_options)
    model = build_model(cfg.get('model')).eval()
    load_model_weights(model, load_checkpoint(args.checkpoint, torch.device('cpu')), strict=True,
                       source=args.checkpoint)
    os.makedirs(args.out, exist_ok=True)
    size = tuple(int(v) for v in cfg.get('img_wh', (640, 480)))
    contour = DrivableContour()
    summary = [process(model, p, args, size, contour) for p in paths[:args.limit]]
    with open(os.path.join(args.out, 'summary.json'), 'w') as f:
        json.dump(summary, f, indent=1)
    print(f'wrote {len(summary)} overlays to {args.out}')
    return 0


if __name__ == '__main__':
    run(main)
