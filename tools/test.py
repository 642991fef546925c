"""Evaluate a checkpoint: ``python tools/test.py CONFIG CHECKPOINT [--eval det map motion]``.

Writes the nuScenes submission (``results_nusc.json``), the map and motion predictions, and
``metrics.json`` (flat keys), then prints the leaderboard tables (docs/training.md).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402
from bevstack.engine.build import register_builtins  # noqa: E402
from bevstack.engine import (build_dataset, build_eval_dataloader,  # noqa: E402
                             build_metrics, build_model, default_device, init_dist,
                             load_checkpoint, load_model_weights, run_inference, setup_env)
from bevstack.engine.dist import destroy_dist, get_rank, is_main_process  # noqa: E402
from bevstack.engine.evaluator import metric_task  # noqa: E402
from bevstack.engine.logger import RunLogger  # noqa: E402
from bevstack.evaluation import PredictionRecorder, format_leaderboard, save_predictions  # noqa: E402
from bevstack.deploy.backend import add_backend_args, select_backend  # noqa: E402

TASKS = ('det', 'map', 'motion')


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description='Run inference with a checkpoint and score it (docs/training.md).',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=epilog('python tools/test.py configs/quantify/quantify_r18_synthetic_tiny.py '
                      'work_dirs/quantify_r18_synthetic_tiny/latest.pth --split val --eval det map'))
    p.add_argument('config', help='the config the checkpoint was trained with (.py; a work dir\'s '
                                  'config.py works)')
    p.add_argument('checkpoint', help='checkpoint file (.pth), e.g. WORK_DIR/latest.pth')
    p.add_argument('--work-dir', help='output folder (default: work_dirs/<config name>/test)')
    p.add_argument('--eval', nargs='+', choices=TASKS, default=None,
                   help='tasks to score (default: every metric in evaluation.metrics)')
    p.add_argument('--format-only', action='store_true',
                   help='write the submission files without scoring (e.g. the test split)')
    p.add_argument('--out', help='path of the nuScenes submission (default: WORK_DIR/results_nusc.json)')
    p.add_argument('--split', default='test', help="which data.<split> to run (default: 'test')")
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='override config keys, e.g. data.test.data_root=data/nuscenes '
                        'data.samples_per_gpu=2')
    p.add_argument('--launcher', choices=['none', 'pytorch'], default='none',
                   help="'pytorch' under torchrun to split the split over processes")
    add_backend_args(p)
    add_debug_flag(p)
    return p.parse_args(argv)


def detection_formatter(cfg, metrics, dataset):
    """The NuScenesDetectionMetric that writes the submission: the scored one, else one built
    from the config's det metric only to format (``--format-only`` / ``--eval map``)."""
    for m in metrics:
        if type(m).__name__ == 'NuScenesDetectionMetric':
            return m, False
    cfgs = [c for c in (cfg.get('evaluation') or {}).get('metrics', [])
            if metric_task(c) == 'det']
    if not cfgs:
        return None, False
    return build_metrics(cfgs[:1], dataset)[0], True


def save_outputs(work_dir, recorder, det_metric, out_path, log) -> None:
    """The nuScenes submission plus the map / motion prediction files (docs/evaluation.md)."""
    written = save_predictions(work_dir, recorder.predictions, recorder.gts, det_metric)
    if 'det' in written:
        shutil.copyfile(written['det'], out_path)
        written['submission'] = out_path
    else:
        log.info('no NuScenesDetectionMetric in evaluation.metrics: no nuScenes submission written')
    for kind, path in written.items():
        log.info(f'wrote {kind}: {path}')


def leaderboard(results, metrics=()) -> str:
    """The paper's tables for the standard keys, the tables of metrics that format their own
    (``metric.format_table(results)``), then any other key one per line."""
    known_keys = any(k.startswith(('det/', 'map/', 'motion/', 'semelev/')) for k in results)
    text = format_leaderboard(results) if known_keys else ''
    formatted = [(m, m.format_table(results)) for m in metrics if hasattr(m, 'format_table')]
    tables = [t for _, t in formatted if t]
    per_class = tuple(f'{m.prefix}/' for m, t in formatted if t and getattr(m, 'per_class_table', False))
    known = ('det/', 'map/', 'motion/')
    rest = [f'{k:32s} {v:.4f}' for k, v in results.items()
            if not k.startswith(known) and not (k.startswith(per_class) and k.count('/') > 1)]
    return '\n'.join(([text] if text.strip() else []) + tables + rest)


def write_metrics(results, path: str) -> None:
    clean = {k: (v if math.isfinite(v) else None) for k, v in results.items()}  # strict JSON
    tmp = f'{path}.tmp'
    with open(tmp, 'w') as f:
        json.dump(clean, f, indent=2, sort_keys=True)
    os.replace(tmp, path)


@tool_main
def main(argv=None) -> int:
    register_builtins()
    args = parse_args(argv)
    cfg = load_config(args.config, args.cfg_options)
    init_dist(args.launcher)
    try:
        name = os.path.splitext(os.path.basename(args.config))[0]
        work_dir = os.path.abspath(args.work_dir or os.path.join('work_dirs', name, 'test'))
        os.makedirs(work_dir, exist_ok=True)
        setup_env(int(cfg.get('seed', 0) or 0), rank=get_rank())
        log = RunLogger(work_dir, tensorboard=False)
        device = default_device()
        model = build_model(cfg.get('model')).to(device)
        load_model_weights(model, load_checkpoint(args.checkpoint, device), strict=True,
                           source=args.checkpoint)
        data = cfg.get('data') or {}
        dataset = build_dataset(data, args.split)
        loader = build_eval_dataloader(model, dataset, int(data.get('samples_per_gpu', 1)),
                                       int(data.get('workers_per_gpu', 0)))
        metrics = [] if args.format_only else build_metrics(
            (cfg.get('evaluation') or {}).get('metrics', []), dataset, args.eval)
        det_metric, format_only_det = detection_formatter(cfg, metrics, dataset)
        recorder = PredictionRecorder()
        sinks = [recorder] + ([det_metric] if format_only_det else [])
        log.info(f'inference on data.{args.split}: {len(dataset)} samples, checkpoint {args.checkpoint}')
        predictor = select_backend(args.backend, model, args.onnx)  # the eager model or onnxruntime
        results = run_inference(predictor, loader, metrics, device, sinks=sinks, log=log)
        if is_main_process():
            if not args.format_only:
                write_metrics(results, os.path.join(work_dir, 'metrics.json'))
                log.info(f'wrote {os.path.join(work_dir, "metrics.json")}')
                print(leaderboard(results, metrics), flush=True)
            save_outputs(work_dir, recorder, det_metric,
                         os.path.abspath(args.out or os.path.join(work_dir, 'results_nusc.json')), log)
        log.close()
        return 0
    finally:
        destroy_dist()


if __name__ == '__main__':
    run(main)
