"""Side-by-side timing of bevstack's nuScenes detection evaluation vs the devkit, in one run.

    python tools/benchmark_eval.py [--scale 1.0] [--cache-dir /tmp/bevstack_bench_eval] [--repeats 3]

Generates once (cached in --cache-dir) a val-sized synthetic world with generate_world
(render=False, v1.0-trainval, the devkit's `val` scene names, 40 samples/scene, ~50 GT
boxes/sample) and ~1.5 noisy predictions per GT box as a submission JSON, then measures:
 (a) the metric core on in-memory arrays vs the devkit's DetectionEval.evaluate();
 (b) the file-to-metrics path (tools/eval_nuscenes.py's run_eval) with the GT cache warm and
     cold vs the devkit's NuScenes(...) + DetectionEval(...).main(); and the JSON parse floor.
Numbers of both sides are compared (max |diff| over every metric).  --scale 0.1 for development.
"""
import argparse
import contextlib
import io
import json
import os
import shutil
import statistics
import sys
import time

import numpy as np
import orjson

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402

from bevstack.evaluation.detection import DetBoxes, DetectionProtocol, evaluate_detection  # noqa: E402
from bevstack.evaluation.detection.filters import filter_mask  # noqa: E402
from bevstack.evaluation.gt_cache import build_ground_truth, cache_path, load_ground_truth, predefined_splits  # noqa: E402
from bevstack.evaluation.nuscenes_eval import run_eval  # noqa: E402
from bevstack.evaluation.json_io import gc_paused, overwrite_nan_literals  # noqa: E402
from bevstack.evaluation.submission import (boxes_to_results, default_meta,  # noqa: E402
                                            load_submission, write_submission)

VERSION, SPLIT = 'v1.0-trainval', 'val'


def make_world(root, scale, samples_per_scene, agents):
    if os.path.isfile(os.path.join(root, VERSION, 'sample_annotation.json')):
        return
    from bevstack.datasets.synthetic import generate_world
    names = predefined_splits()[SPLIT]
    names = names[:max(2, int(round(len(names) * scale)))]
    generate_world(root, version=VERSION, scenes=len(names), samples_per_scene=samples_per_scene,
                   render=False, agents_per_scene=agents, scene_names=names, seed=0)


def make_predictions(root, path, seed=0):
    """~1.05 noisy detections per GT (misses, duplicates) plus false positives, global frame."""
    if os.path.isfile(path):
        return
    gt = build_ground_truth(root, VERSION, SPLIT)
    rng = np.random.default_rng(seed)
    b = gt.boxes
    n = len(b)
    src = np.r_[np.flatnonzero(rng.random(n) < 0.85), np.flatnonzero(rng.random(n) < 0.2)]
    m = len(src)
    vel = np.where(rng.random((m, 1)) < 0.05, np.nan, np.nan_to_num(b.velocity[src]) + rng.normal(0, .5, (m, 2)))
    tp = DetBoxes(b.sample_idx[src], b.labels[src], b.translation[src] + rng.normal(0, 0.6, (m, 3)),
                  b.size[src] * rng.uniform(0.8, 1.2, (m, 3)), b.yaw[src] + rng.normal(0, 0.3, m), vel,
                  np.where(rng.random(m) < 0.8, b.attrs[src], -1), np.round(rng.random(m), 3))
    n_fp = int(0.45 * n)
    s_fp = rng.integers(0, len(gt.sample_tokens), n_fp)
    xyz = gt.ego_xyz[s_fp] + np.c_[rng.uniform(-50, 50, (n_fp, 2)), rng.uniform(0, 2, n_fp)]
    fp = DetBoxes(s_fp, rng.integers(0, 10, n_fp), xyz, rng.uniform(0.5, 4, (n_fp, 3)),
                  rng.uniform(-3, 3, n_fp), rng.normal(0, 2, (n_fp, 2)), np.full(n_fp, -1),
                  np.round(rng.random(n_fp) * 0.6, 3))
    pred = DetBoxes.concat([tp, fp])
    pred = pred.take(np.argsort(pred.sample_idx, kind='stable'))
    counts = np.bincount(pred.sample_idx, minlength=len(gt.sample_tokens))
    keep = np.ones(len(pred), bool)  # respect the 500-boxes-per-sample limit
    start = np.r_[0, np.cumsum(counts)[:-1]]
    rank = np.arange(len(pred)) - np.repeat(start, counts)
    keep &= rank < 500
    pred = pred.take(keep)
    from bevstack.constants import DEFAULT_ATTRIBUTE, DETECTION_CLASSES
    from bevstack.evaluation.detection.boxes import ATTR_INDEX
    defaults = np.array([ATTR_INDEX[DEFAULT_ATTRIBUTE[c]] for c in DETECTION_CLASSES])
    pred.attrs = np.where(pred.attrs < 0, defaults[pred.labels], pred.attrs)
    write_submission(path, boxes_to_results(pred, gt.sample_tokens, gt.sample_tokens), default_meta())


def timed(fn, repeats):
    """-> (last result, median wall s, wall times, median CPU s of this process)."""
    out, times, cpu = None, [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        out = None  # freeing the result is not part of the next measurement
    return out, statistics.median(times), times, statistics.median(cpu)


def run_devkit(root, result_path, out_dir):
    from nuscenes import NuScenes
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    quiet = io.StringIO()
    with contextlib.redirect_stdout(quiet), contextlib.redirect_stderr(quiet):
        t0, c0 = time.perf_counter(), time.process_time()
        nusc = NuScenes(version=VERSION, dataroot=root, verbose=False)
        t1 = time.perf_counter()
        ev = DetectionEval(nusc, config_factory('detection_cvpr_2019'), result_path, SPLIT, out_dir,
                           verbose=False)
        t2 = time.perf_counter()
        summary = ev.main(render_curves=False)
        t3, c3 = time.perf_counter(), time.process_time()
    return summary, {'nuscenes_load': t1 - t0, 'init': t2 - t1, 'main': t3 - t2,
                     'evaluate': summary['eval_time'], 'total': t3 - t0, 'total_cpu': c3 - c0}


def max_diff(ours, theirs):
    worst = 0.0
    for key in ('mean_ap', 'nd_score'):
        worst = max(worst, abs(ours[key] - theirs[key]))
    for sect in ('tp_errors', 'mean_dist_aps'):
        for k, v in theirs[sect].items():
            if not (np.isnan(v) and np.isnan(ours[sect][k])):
                worst = max(worst, abs(ours[sect][k] - v))
    for c, d in theirs['label_tp_errors'].items():
        for k, v in d.items():
            if not (np.isnan(v) and np.isnan(ours['label_tp_errors'][c][k])):
                worst = max(worst, abs(ours['label_tp_errors'][c][k] - v))
    return worst


TARGETS = (('speedup_core', '>=', 150), ('speedup_file_warm', '>=', 30), ('speedup_file_cold', '>=', 15),
           ('speedup_file_warm_cpu', '>=', 30), ('speedup_file_cold_cpu', '>=', 15),
           ('warm_over_orjson', '<=', 1.3), ('warm_over_orjson_gc_paused', '<=', 1.3),
           ('warm_over_orjson_cpu', '<=', 1.3), ('warm_over_orjson_gc_paused_cpu', '<=', 1.3),
           ('max_abs_diff', '<=', 1e-9))


def report(stats: dict) -> str:
    """The ratios and their targets, one line each."""
    lines = []
    for key, op, target in TARGETS:
        if key in stats:
            v = stats[key]
            ok = v >= target if op == '>=' else v <= target
            lines.append(f'{key:28s} {v:10.4g}   target {op} {target:g}   {"met" if ok else "NOT met"}')
    return '\n'.join(lines)


@tool_main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter,
                                 epilog=epilog('python tools/benchmark_eval.py --scale 0.1 --repeats 1 --out bench.json'))
    ap.add_argument('--scale', type=float, default=1.0, help='fraction of the 150 val scenes')
    ap.add_argument('--cache-dir', default='/tmp/bevstack_bench_eval', help='where the generated world is kept')
    ap.add_argument('--samples-per-scene', type=int, default=40, help='key frames per generated scene')
    ap.add_argument('--agents-per-scene', type=int, default=230, help='agents per generated scene')
    ap.add_argument('--repeats', type=int, default=3, help='timed repetitions (median reported)')
    ap.add_argument('--skip-devkit', action='store_true', help='time bevstack only, not the devkit')
    ap.add_argument('--skip-stdlib', action='store_true',
                    help='leave out the stdlib json.load floors (the slowest floors; orjson is the target)')
    ap.add_argument('--out', default=None, help='write the numbers as JSON here')
    add_debug_flag(ap)
    args = ap.parse_args(argv)
    root = os.path.join(args.cache_dir, f'world_s{args.scale:g}_a{args.agents_per_scene}_n{args.samples_per_scene}')
    result_path = os.path.join(root, 'results.json')
    t0 = time.perf_counter()
    make_world(root, args.scale, args.samples_per_scene, args.agents_per_scene)
    make_predictions(root, result_path)
    print(f'world + predictions ready in {time.perf_counter() - t0:.1f}s ({root})')
    protocol = DetectionProtocol()
    gt_cache = os.path.join(args.cache_dir, f'gtcache_s{args.scale:g}')

    # JSON parse floors: the stdlib, and orjson on the same bytes (NaN literals, which orjson
    # refuses, overwritten beforehand as json_io does), plain and with the GC paused
    def parse():
        with open(result_path) as f:
            return json.load(f)

    def parse_gc_paused():
        with gc_paused():
            return parse()
    t_parse = t_parse_nogc = float('nan')
    if not args.skip_stdlib:
        _, t_parse, _, _ = timed(parse, args.repeats)
        _, t_parse_nogc, _, _ = timed(parse_gc_paused, args.repeats)
    with open(result_path, 'rb') as f:
        raw = bytearray(f.read())
    overwrite_nan_literals(raw)
    raw = bytes(raw)
    _, t_orjson, _, c_orjson = timed(lambda: orjson.loads(raw), args.repeats)

    def orjson_gc_paused():
        with gc_paused():
            return orjson.loads(raw)
    _, t_orjson_nogc, _, c_orjson_nogc = timed(orjson_gc_paused, args.repeats)
    del raw

    # (b) cold: no GT cache
    shutil.rmtree(gt_cache, ignore_errors=True)
    quiet = io.StringIO()
    t1, c1 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(quiet):
        ours_summary = run_eval(result_path, root, VERSION, SPLIT, os.path.join(args.cache_dir, 'out_ours'),
                                gt_cache, details=False)
    t_cold, c_cold = time.perf_counter() - t1, time.process_time() - c1
    assert os.path.isfile(cache_path(root, VERSION, SPLIT, gt_cache))

    def warm():
        with contextlib.redirect_stdout(io.StringIO()):
            return run_eval(result_path, root, VERSION, SPLIT, os.path.join(args.cache_dir, 'out_ours'),
                            gt_cache, details=False)
    _, t_warm, _, c_warm = timed(warm, args.repeats)

    # (a) core on in-memory arrays
    gt = load_ground_truth(root, VERSION, SPLIT, gt_cache)
    pred, _ = load_submission(result_path, gt)
    gt_f = gt.filtered(protocol)
    pred_f = pred.take(filter_mask(pred, gt.ego_xyz, gt.racks, protocol))
    _, t_core, _, _ = timed(lambda: evaluate_detection(gt_f, pred_f, protocol), args.repeats)
    _, t_filter, _, _ = timed(lambda: (gt.filtered(protocol),
                                    filter_mask(pred, gt.ego_xyz, gt.racks, protocol)), args.repeats)
    stats = {'scale': args.scale, 'samples': len(gt.sample_tokens), 'gt_boxes': len(gt.boxes),
             'gt_after_filters': len(gt_f), 'predictions': len(pred),
             'predictions_after_filters': len(pred_f),
             'file_mb': os.path.getsize(result_path) / 1e6,
             'json_parse_s': t_parse, 'json_parse_gc_paused_s': t_parse_nogc,
             'orjson_loads_s': t_orjson, 'orjson_loads_gc_paused_s': t_orjson_nogc,
             'orjson_loads_cpu_s': c_orjson, 'orjson_loads_gc_paused_cpu_s': c_orjson_nogc,
             'ours_core_s': t_core, 'ours_filters_s': t_filter,
             'ours_file_warm_s': t_warm, 'ours_file_warm_cpu_s': c_warm,
             'ours_file_cold_s': t_cold, 'ours_file_cold_cpu_s': c_cold,
             'warm_over_orjson': t_warm / t_orjson, 'warm_over_orjson_gc_paused': t_warm / t_orjson_nogc,
             'warm_over_orjson_cpu': c_warm / c_orjson,
             'warm_over_orjson_gc_paused_cpu': c_warm / c_orjson_nogc,
             'warm_over_json_gc_paused': t_warm / t_parse_nogc}
    print(report(stats) + "\n" + json.dumps(stats), flush=True)  # bevstack first: the devkit takes minutes
    if not args.skip_devkit:
        theirs, dk = run_devkit(root, result_path, os.path.join(args.cache_dir, 'out_devkit'))
        stats.update({f'devkit_{k}_s': v for k, v in dk.items()})
        stats['max_abs_diff'] = max_diff(ours_summary, theirs)
        stats['speedup_core'] = dk['evaluate'] / t_core
        stats['speedup_file_warm'] = dk['total'] / t_warm
        stats['speedup_file_cold'] = dk['total'] / t_cold
        stats['speedup_file_warm_cpu'] = dk['total_cpu'] / c_warm
        stats['speedup_file_cold_cpu'] = dk['total_cpu'] / c_cold
        print(report(stats))
    print(json.dumps(stats))
    if args.out:
        with open(args.out, 'w') as f:
            json.dump(stats, f, indent=2)
    return stats


if __name__ == '__main__':
    run(main)
