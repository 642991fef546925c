"""Exported (onnxruntime) vs eager, side by side: parity, metrics, latency, graph size (docs/deployment.md).

    python tools/benchmark_deploy.py [--configs C ...] [--checkpoint CKPT] [--world data/synthetic]
                                     [--threads 2] [--samples 10] [--work-dir work_dirs/deploy_bench]
                                     [--hit-sets first|split|none] [--hit-margin 0.05]

Per config: random weights (seed 0) or ``--checkpoint``; exported with tools/export.py's code; over every
sample of the world's val split: decoded tensors within 1e-4, the same kept boxes, and the project's
metrics (det / map / motion) of eager fp32 and onnxruntime; latency: onnxruntime (CPU provider,
``--threads``) against eager torch as configured and eager fp32, interleaved rounds, medians; the
graph's node count and file size. A streaming (temporal) config is compared over whole scenes in time
order (each runner from zeros, carrying its state) and timed on consecutive frames. The export samples,
per camera, only the BEV queries baked from the val calibrations (``--hit-sets``, deploy/static_hits.py),
as the configured model's ``gather_hits`` does eagerly. The last line is JSON.
"""
from __future__ import annotations

import argparse
import copy
import itertools
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import torch  # noqa: E402

from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402
from bevstack.config import Config  # noqa: E402
from bevstack.deploy import ExportError, export_model, open_predictor, prepare_for_export  # noqa: E402
from bevstack.deploy.static_hits import DEFAULT_MARGIN  # noqa: E402
from bevstack.deploy.bench import graph_stats, interleaved_latency, metric_parity, tensor_parity  # noqa: E402
from bevstack.engine import (build_dataset, build_eval_dataloader, build_metrics, build_model,  # noqa: E402
                             load_checkpoint, load_model_weights, run_inference)
from bevstack.engine.build import register_builtins  # noqa: E402
from bevstack.models.temporal.streaming import is_streaming_model, reset_streaming  # noqa: E402

CONFIGS = ['configs/quantify/quantify_r18_synthetic_tiny.py', 'configs/quantify/quantify_r18_synthetic_tiny_std_attn.py',
           'configs/quantify/quantify_r18_synthetic_tiny_temporal.py']
METRICS = [dict(type='NuScenesDetectionMetric'), dict(type='BEVMapSegMetric'), dict(type='MotionMetric')]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=epilog('python tools/benchmark_deploy.py --configs '
                                              'configs/quantify/quantify_r18_synthetic_tiny.py --samples 5'))
    p.add_argument('--configs', nargs='+', default=CONFIGS, help='configs to export and compare')
    p.add_argument('--checkpoint', help='weights for the first config (default: random, seed 0)')
    p.add_argument('--world', default='data/synthetic', help='synthetic world root (with its info cache)')
    p.add_argument('--threads', type=int, default=2, help='threads of both runners')
    p.add_argument('--samples', type=int, default=10, help='timed rounds per runner')
    p.add_argument('--work-dir', default='work_dirs/deploy_bench', help='where exports and results go')
    p.add_argument('--frames', type=int, help='compare parity and metrics on the first N val frames (default: all)')
    p.add_argument('--hit-sets', choices=('first', 'split', 'none'), default='first',
                   help="the export's static hit sets: from the first val frame's calibration (default), the union "
                        "over the val split's, or none (every BEV query sampled masked)")
    p.add_argument('--hit-margin', type=float, default=DEFAULT_MARGIN, help='grow the hit sets by this fraction of '
                   f'the image on every side (default {DEFAULT_MARGIN})')
    add_debug_flag(p)
    return p.parse_args(argv)


def one_config(path: str, args, ckpt) -> dict:
    cfg = Config.fromfile(path).to_dict()
    for split in ('val', 'test'):
        cfg['data'][split]['data_root'] = args.world
    torch.manual_seed(0)
    configured = build_model(cfg['model']).eval()
    if ckpt:
        load_model_weights(configured, load_checkpoint(ckpt, 'cpu'), strict=True, source=ckpt)
    dataset = build_dataset(cfg['data'], 'val')
    loader = build_eval_dataloader(configured, dataset, 1, 0)
    if args.frames:  # the first N frames in the loader's order (whole scenes first for a streaming model)
        loader = list(itertools.islice(loader, args.frames))
    batches = list(loader)
    calibrations = {'first': batches[0]['ego2img'], 'split': torch.cat([b['ego2img'] for b in batches]),
                    'none': None}[args.hit_sets]
    eager = prepare_for_export(copy.deepcopy(configured), calibrations, tuple(batches[0]['img'].shape[-2:]),
                               args.hit_margin)
    out_dir = os.path.join(args.work_dir, os.path.splitext(os.path.basename(path))[0])
    try:
        manifest = export_model(eager, batches[0], out_dir, tracker=cfg['model'].get('history_velocity'))
    except ExportError as err:  # recorded: the other configs still run
        return dict(config=path, weights=ckpt or 'random (seed 0)', export_error=str(err))
    onnx_path = os.path.join(out_dir, 'model.onnx')
    predictor = open_predictor(onnx_path, threads=args.threads)
    streaming = is_streaming_model(eager)  # then every pass below starts each runner from zeros, in scene order
    metrics = {}
    cfgs = [dict(c, allow_missing=True) if c['type'] == 'NuScenesDetectionMetric' and args.frames else c
            for c in METRICS]  # --frames: the detection metric scores the processed frames only
    for name, runner in (('eager_fp32', eager), ('onnxruntime', predictor)):
        reset_streaming(runner)
        metrics[name] = run_inference(runner, loader, build_metrics(cfgs, dataset), torch.device('cpu'))
    fresh = copy.deepcopy(eager)
    for runner in (fresh, predictor):
        reset_streaming(runner)
    parity = tensor_parity(fresh, predictor, batches)  # a streaming model: over whole scenes
    runners = dict(eager_configured=configured, eager_fp32=eager, onnxruntime=predictor)
    for runner in runners.values():
        reset_streaming(runner)
    with torch.inference_mode():
        latency = interleaved_latency({n: _next_frame(r, batches if streaming else batches[:1])
                                       for n, r in runners.items()}, samples=args.samples)
    ratio = {k: round(latency['onnxruntime']['median_ms'] / latency[k]['median_ms'], 3)
             for k in ('eager_configured', 'eager_fp32')}
    keys = ('det/mAP', 'det/NDS', 'map/mIoU', 'motion/minADE')
    return dict(config=path, weights=ckpt or 'random (seed 0)', samples=len(dataset),
                streaming=streaming, frames_timed='the next frame of the scenes, in turn' if streaming else 'one batch',
                tensor_parity=parity,
                metric_parity=metric_parity(metrics['eager_fp32'], metrics['onnxruntime']),
                metrics={n: {k: m.get(k) for k in keys} for n, m in metrics.items()},
                latency=latency, onnx_over_eager=ratio, graph=graph_stats(onnx_path), export_parity=manifest.parity,
                hit_sets=manifest.hit_sets or 'none (every query sampled)',
                **({'motion_graph': graph_stats(os.path.join(out_dir, manifest.stream['motion']['file']))}
                   if manifest.stream.get('motion') else {}))


def _next_frame(runner, batches):
    """A call that predicts the runner's next batch, cycling (a streaming runner carries its state)."""
    frames = itertools.cycle(batches)
    return lambda: runner.predict(next(frames))


@tool_main
def main(argv=None) -> int:
    register_builtins()
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    results = [one_config(path, args, args.checkpoint if i == 0 else None) for i, path in enumerate(args.configs)]
    for res in (r for r in results if 'export_error' not in r):
        print(f"{res['config']}: ORT/eager {res['onnx_over_eager']}, parity {res['tensor_parity']['max_abs']}, "
              f"metrics max diff {res['metric_parity']['max_abs']}, graph {res['graph']['nodes']} nodes "
              f"{res['graph']['file_mb']} MB")
    print(json.dumps(dict(threads=args.threads, results=results)))
    return 0


if __name__ == '__main__':
    run(main)
