"""The dense-map families exported (onnxruntime) vs eager: parity and latency (docs/benchmarks_deploy.md).

    python tools/benchmark_deploy_maps.py [--threads 1] [--samples 5] [--inputs 3]
                                          [--work-dir work_dirs/deploy_bench_maps]

The two tiny configs (semantic/elevation ``pointbev_semelev_r18_synthetic_tiny.py`` at 240 x 320 on the
robot rig, drivable ``segformer_b0_offroad_synthetic_tiny.py`` at its 192 x 256), random weights (seed 0), exported
with tools/export.py's code. On ``--inputs`` random normalised inputs: max |ORT - eager| of the float maps and
the differing elements of the label maps (argmax near-ties); latency of ``predict`` (the drivable one without
depth: the rejection is the same Python step after either runtime), interleaved rounds, medians; graph size.
tools/benchmark_deploy.py is the camera detection models' (world, detection metrics). The last line is JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from types import SimpleNamespace

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import torch  # noqa: E402

from bevstack.cli import add_debug_flag, run, tool_main  # noqa: E402
from bevstack.config import Config  # noqa: E402
from bevstack.deploy import open_predictor  # noqa: E402
from bevstack.deploy.bench import graph_stats, interleaved_latency  # noqa: E402
from bevstack.deploy.families import family_module  # noqa: E402
from bevstack.deploy.map_export import map_parity  # noqa: E402
from bevstack.engine import build_model  # noqa: E402
from bevstack.engine.build import register_builtins  # noqa: E402

CONFIGS = {'configs/semelev/pointbev_semelev_r18_synthetic_tiny.py': (240, 320),  # the robot world's images
           'configs/drivable/segformer_b0_offroad_synthetic_tiny.py': None}  # its img_wh


def bench_config(config: str, img_size, args) -> dict:
    cfg = Config.fromfile(config)
    model_cfg = cfg.to_dict()['model']
    if model_cfg['type'] == 'ImageSegmentor':  # the ENet counts read the train labels; random weights need none
        model_cfg['decode_head']['loss']['class_counts'] = None
    torch.manual_seed(0)
    model = build_model(model_cfg).eval()
    out = os.path.join(args.work_dir, os.path.splitext(os.path.basename(config))[0])
    cli = SimpleNamespace(batch=1, img_size=img_size, hit_sets=None, hit_margin=None, out=out, opset=None,
                          dynamic_batch=False)
    manifest = family_module(model_cfg['type']).export_cli(cfg, model, cli, config=os.path.abspath(config))
    path = os.path.join(out, 'model.onnx')
    predictor = open_predictor(path, threads=args.threads)
    shapes = {n: spec['shape'] for n, spec in manifest.inputs.items()}
    rig = family_module(model_cfg['type']).export_sample(cfg, model, 1, img_size)['ego2img'] \
        if 'ego2img' in shapes else None  # the export sample's rig (the calibration is an input, not a weight)
    batches = []
    for seed in range(args.inputs):
        g = torch.Generator().manual_seed(100 + seed)
        batch = {'img': torch.randn(shapes['img'], generator=g)}
        if rig is not None:
            batch['ego2img'] = rig
        batches.append(batch)
    diffs: dict = {}
    for batch in batches:
        eager = {k: v for k, v in model.predict(batch)[0].items() if torch.is_tensor(v)}
        got = {k: v for k, v in predictor.predict(batch)[0].items() if torch.is_tensor(v)}
        one = map_parity({k: v.numpy() for k, v in got.items()}, {k: v.numpy() for k, v in eager.items()}, source=path)
        for key, value in one.items():  # the largest difference; the differing elements summed
            diffs[key] = diffs.get(key, 0.0) + value if key.endswith('n_differ') else max(diffs.get(key, 0.0), value)
    runners = {'eager': lambda: model.predict(batches[0]), 'onnxruntime': lambda: predictor.predict(batches[0])}
    lat = interleaved_latency(runners, warmup=1, samples=args.samples)
    return dict(config=config, inputs=shapes, outputs={n: s['shape'] for n, s in manifest.outputs.items()},
                parity=diffs, parity_export_sample=manifest.parity, latency_ms=lat,
                ort_over_eager=lat['onnxruntime']['median_ms'] / lat['eager']['median_ms'], graph=graph_stats(path))


@tool_main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--threads', type=int, default=1, help='torch and onnxruntime intra-op threads')
    p.add_argument('--samples', type=int, default=5, help='timed rounds (after one warm-up)')
    p.add_argument('--inputs', type=int, default=3, help='random inputs compared')
    p.add_argument('--work-dir', default='work_dirs/deploy_bench_maps')
    add_debug_flag(p)
    args = p.parse_args(argv)
    register_builtins()
    torch.set_num_threads(args.threads)
    results = [bench_config(c, hw, args) for c, hw in CONFIGS.items()]
    for r in results:
        print(f"{r['config']}: ORT/eager {r['ort_over_eager']:.3f}x, parity {r['parity']}", flush=True)
    print(json.dumps(results))
    return 0


if __name__ == '__main__':
    run(main)
