"""IndoorBEV export side by side with eager: parity and latency on real scans of the indoor world.

``python -m bevstack.deploy.indoorbev_bench --config configs/indoorbev/indoorbev_tiny_synthetic.py --world DIR``
exports the config (random weights unless ``--checkpoint``), then on each scan of the world: max |ORT - eager|
of the head tensors, whether the kept segments and the panoptic map are the same, and the median latency
of the eager ``predict``, the eager fixed-capacity form (``decode_tensors``) and onnxruntime (the predictor,
padding included), run in turn every round (``bench.interleaved_latency``). Prints one JSON line.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
from typing import Optional

import numpy as np
import torch

from .bench import graph_stats, interleaved_latency
from .indoorbev_export import POINT_OUTPUTS, export_indoorbev, point_sample
from .indoorbev_predictor import IndoorBEVOnnxPredictor, pad_scans, split_mask_outputs

__all__ = ['load_world_scans', 'measure']


def load_world_scans(world: str, limit: int = 4) -> list:
    """The first ``limit`` LIDAR_TOP scans of an indoor world ((N, 5) float32 x, y, z, intensity, line)."""
    files = sorted(glob.glob(os.path.join(world, 'samples', 'LIDAR_TOP', '*.pcd.bin')))[:limit]
    if not files:
        raise FileNotFoundError(f'{world}/samples/LIDAR_TOP/*.pcd.bin: no scans; make a world with '
                                f'tools/create_data.py synthetic --world indoor --out DIR')
    return [torch.from_numpy(np.fromfile(f, dtype=np.float32).reshape(-1, 5)) for f in files]


def measure(model, scans, out_dir: str, n_max: int, threads: int = 1, warmup: int = 1, samples: int = 5,
            predictor_kwargs: Optional[dict] = None) -> dict:
    torch.set_num_threads(threads)
    model.eval()
    manifest = export_indoorbev(model, point_sample(model, 1, n_max), out_dir)
    predictor = IndoorBEVOnnxPredictor(os.path.join(out_dir, 'model.onnx'), threads=threads, **(predictor_kwargs or {}))
    worst = {k: 0.0 for k in POINT_OUTPUTS}
    same, kept = True, []
    for scan in scans:
        points, counts = pad_scans([scan], predictor.spec)
        ref = model.decode_tensors(dict(points=points, num_points=counts))
        got = predictor.predict_tensors([scan])
        for k in POINT_OUTPUTS:
            a, b = got[k], ref[k]
            d = float((a != b).sum()) if not a.is_floating_point() else float((a - b).abs().max())
            worst[k] = max(worst[k], d)
        e = model.predict({'points': [scan]})[0]
        o = split_mask_outputs(got, spec=predictor.spec)[0]  # the predictor's predict of got
        same &= all(torch.equal(e[k], o[k]) for k in ('masks', 'labels', 'panoptic'))
        kept.append(len(e['labels']))
    one = scans[:1]
    points, counts = pad_scans(one, predictor.spec)
    latency = interleaved_latency(dict(
        eager_predict=lambda: model.predict({'points': one}),
        eager_fixed_capacity=lambda: model.decode_tensors(dict(points=points, num_points=counts)),
        onnxruntime=lambda: predictor.predict({'points': one})), warmup, samples)
    med = {k: v['median_ms'] for k, v in latency.items()}
    return dict(scans=len(scans), points=[len(s) for s in scans], in_range=counts.tolist(), n_max=n_max,
                kept_segments=kept, max_abs=worst, same_kept_segments_and_panoptic=bool(same), latency=latency,
                ort_over_eager=round(med['onnxruntime'] / med['eager_predict'], 3),
                ort_over_eager_fixed=round(med['onnxruntime'] / med['eager_fixed_capacity'], 3),
                graph=graph_stats(os.path.join(out_dir, 'model.onnx')), export_parity=manifest.parity,
                threads=threads)


def main(argv=None) -> int:
    from ..cli import load_config
    from ..engine import build_model, load_checkpoint, load_model_weights
    from ..engine.build import register_builtins
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--config', required=True)
    p.add_argument('--world', required=True, help='an indoor world (tools/create_data.py synthetic --world indoor)')
    p.add_argument('--checkpoint')
    p.add_argument('--out', default='work_dirs/indoorbev_onnx_bench')
    p.add_argument('--max-points', type=int, default=32768)
    p.add_argument('--scans', type=int, default=4)
    p.add_argument('--threads', type=int, default=1)
    p.add_argument('--samples', type=int, default=5)
    p.add_argument('--cfg-options', nargs='+', default=[])
    args = p.parse_args(argv)
    register_builtins()
    torch.manual_seed(0)
    model = build_model(load_config(args.config, args.cfg_options).get('model'))
    if args.checkpoint:
        load_model_weights(model, load_checkpoint(args.checkpoint, 'cpu'), strict=True, source=args.checkpoint)
    out = measure(model, load_world_scans(args.world, args.scans), args.out, args.max_points, args.threads,
                  samples=args.samples)
    print(json.dumps(dict(config=args.config, checkpoint=args.checkpoint, torch=torch.__version__, **out)))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
