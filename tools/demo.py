"""The README's main job (``make demo``): synthetic data -> train -> test -> leaderboard + PNGs.

Creates the synthetic world under ``data/synthetic`` if absent, trains
``configs/quantify/quantify_r18_synthetic_tiny.py``, tests it on the synthetic val split, draws
a few samples, and checks that the model learned (mAP >= 0.22, NDS >= 0.34, map mIoU >= 0.35, motion
minADE <= 0.8x the zero-motion prediction) within the time bar of the CPU class (20 min on AVX2, 12 min
with AVX-512 / AMX). Exit code 0 only when every step ran and every bar is met.
"""
from __future__ import annotations

import argparse
import importlib
import io
import json
import os
import re
import resource
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from bevstack import cli  # noqa: E402

CONFIG = 'configs/quantify/quantify_r18_synthetic_tiny.py'
DATA_ROOT = 'data/synthetic'
VERSION = 'v1.0-mini'
DEMO_WORLD = ('--scenes', '10', '--samples-per-scene', '30', '--image-size', '352x192', '--seed', '0',
              '--agents-per-scene', '50')
TARGETS = (('det/mAP', '>=', 0.22), ('det/NDS', '>=', 0.34), ('map/mIoU', '>=', 0.35))
MOTION_RATIO = 0.8
TIME_BAR_MIN = {'avx2': 20.0, 'avx512': 12.0}  # by CPU class (issue 21); AMX / AVX512-BF16 count as avx512
AFTER_TRAIN_S = 100.0  # test + pictures on the demo world, for the ETA (docs/benchmarks.md)
_ETA_LINE = re.compile(r'iter (\d+)/(\d+) .* eta ([\d.]+)min')

# (what, how to check, which issue builds it)
REQUIRED = (
    ('tools/create_data.py', lambda: os.path.isfile(os.path.join(ROOT, 'tools/create_data.py')), 'data'),
    (CONFIG, lambda: os.path.isfile(os.path.join(ROOT, CONFIG)), 'model'),
    ('configs/_base_/datasets/synthetic_tiny.py',
     lambda: os.path.isfile(os.path.join(ROOT, 'configs/_base_/datasets/synthetic_tiny.py')), 'data'),
    ('NuScenesDataset (bevstack.datasets)', lambda: _registered('DATASETS', 'NuScenesDataset'), 'data'),
    ('MultiTaskBEVDetector (bevstack.models)', lambda: _registered('MODELS', 'MultiTaskBEVDetector'),
     'model'),
    ('NuScenesDetectionMetric / BEVMapSegMetric / MotionMetric (bevstack.evaluation)',
     lambda: all(_registered('METRICS', m) for m in
                 ('NuScenesDetectionMetric', 'BEVMapSegMetric', 'MotionMetric')), 'evaluation'),
    ('bevstack.evaluation.save_predictions / format_leaderboard',
     lambda: all(hasattr(importlib.import_module('bevstack.evaluation'), f)
                 for f in ('save_predictions', 'format_leaderboard')), 'evaluation'),
)


def _registered(registry: str, name: str) -> bool:
    for mod in ('bevstack.datasets', 'bevstack.models', 'bevstack.evaluation'):
        try:
            importlib.import_module(mod)
        except ImportError:
            pass
    from bevstack import registry as reg
    return name in getattr(reg, registry)


def missing_parts():
    out = []
    for what, check, issue in REQUIRED:
        try:
            ok = check()
        except Exception:  # a part that fails to import counts as missing
            ok = False
        if not ok:
            out.append(f'{what} (issue: {issue})')
    return out


def run(cmd, log_path, on_line=None):
    """Run a step, tee its output to ``log_path``; stop the demo if it fails. ``on_line`` sees each
    complete output line."""
    print('$ ' + ' '.join(cmd), flush=True)
    t0 = time.time()
    with open(log_path, 'a') as log:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                env=dict(os.environ, PYTHONPATH=ROOT))
        # newline='': a progress bar's '\r' redraws stay redraws on the terminal; the log keeps only
        # each bar's last state (the pieces ending in '\r' are its intermediate states)
        for piece in io.TextIOWrapper(proc.stdout, encoding='utf-8', errors='replace', newline=''):
            sys.stdout.write(piece)
            sys.stdout.flush()
            if not piece.endswith('\r'):
                log.write(piece)
                if on_line is not None:
                    on_line(piece)
        proc.wait()
    if proc.returncode != 0:
        sys.exit(f'make demo: step failed (exit {proc.returncode}): {" ".join(cmd)}; see {log_path}')
    took = time.time() - t0
    print(f'make demo: {os.path.basename(cmd[1])} took {took / 60:.1f} min', flush=True)
    return took


class EtaPrinter:
    """Prints the demo's whole remaining time from the training log's ETA, after 30 iterations and at
    the half-way point (the first iterations are slower than the rest)."""

    def __init__(self, t_start: float):
        self.t_start, self.marks_done = t_start, set()

    def __call__(self, line: str) -> None:
        m = _ETA_LINE.search(line)
        if not m:
            return
        it, total, eta_min = int(m.group(1)), int(m.group(2)), float(m.group(3))
        for mark in (30, total // 2):
            if it >= mark and mark not in self.marks_done:
                self.marks_done.add(mark)
                elapsed = (time.time() - self.t_start) / 60
                left = eta_min + AFTER_TRAIN_S / 60
                print(f'make demo: ETA {elapsed + left:.1f} min in all ({elapsed:.1f} so far; training '
                      f'{eta_min:.1f} more, then ~{AFTER_TRAIN_S / 60:.1f} of test and pictures)', flush=True)


def host_class():
    """(CPU class, precision path, time bar in minutes) of this machine, as the demo prints them."""
    import torch
    from bevstack.models.utils.precision import bf16_native, cpu_class
    cls = cpu_class()
    bar = TIME_BAR_MIN['avx512'] if cls.startswith(('avx512', 'amx')) else TIME_BAR_MIN['avx2']
    path = ('bf16 backbone + det convs (native bf16)' if bf16_native(torch.device('cpu'))
            else 'fp32 (no native bf16 on this CPU class)')
    return cls, path, bar, torch.get_num_threads()


def world_mismatch(data_root: str):
    """How an existing world differs from the demo's (``DEMO_WORLD``), as 'key: found vs demo' strings."""
    path = os.path.join(data_root, 'synthetic_world.json')
    if not os.path.isfile(path):
        return [f'{path} is missing (not a world written by tools/create_data.py synthetic)']
    with open(path) as f:
        found = json.load(f)
    args = dict(zip(DEMO_WORLD[::2], DEMO_WORLD[1::2]))
    want = {'scenes': int(args['--scenes']), 'samples_per_scene': int(args['--samples-per-scene']),
            'image_size': [int(v) for v in args['--image-size'].split('x')], 'seed': int(args['--seed']),
            'agents_per_scene': int(args['--agents-per-scene']), 'version': VERSION}
    got = dict(found, scenes=len(found.get('scenes', [])))
    return [f'{k}: {got.get(k)!r} vs {v!r}' for k, v in want.items() if got.get(k) != v]


def check_targets(metrics):
    """Lines of the verdict and whether every bar is met."""
    lines, ok = [], True
    for key, op, bar in TARGETS:
        value = metrics.get(key)
        good = value is not None and value >= bar
        ok &= good
        lines.append(f'  {key:28s} {value if value is None else round(value, 4)!s:>8}  (>= {bar})  '
                     f'{"ok" if good else "NOT MET"}')
    ade, zero = metrics.get('motion/minADE'), metrics.get('motion/minADE_zero_motion')
    good = ade is not None and zero is not None and ade <= MOTION_RATIO * zero
    ok &= good
    ratio = ade / zero if good or (ade is not None and zero) else None
    lines.append(f'  motion/minADE / zero-motion  {ratio if ratio is None else round(ratio, 3)!s:>8}  '
                 f'(<= {MOTION_RATIO})  {"ok" if good else "NOT MET"}  (minADE {ade}, zero {zero})')
    return lines, ok


@cli.tool_main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=cli.epilog('python tools/demo.py --work-dir work_dirs/demo',
                                                  'python tools/demo.py --task drivable',
                                                  'python tools/demo.py --task semelev',
                                                  'python tools/demo.py --task indoorbev')
                                + '; 1 also when a bar (mAP, mIoU, minADE, time, memory) is missed')
    p.add_argument('--task', choices=('driving', 'drivable', 'semelev', 'indoorbev'), default='driving',
                   help='driving: the multi-task BEV demo (default); drivable: issue 25 (docs/drivable.md); '
                        'semelev: issue 24 (docs/semelev.md); indoorbev: issue 26 (docs/indoorbev.md)')
    p.add_argument('--work-dir', default=None, help='output folder (default work_dirs/demo; drivable: work_dirs/demo_drivable)')
    p.add_argument('--data-root', default=DATA_ROOT, help=f'the synthetic world, made if absent (default {DATA_ROOT})')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='overrides passed to tools/train.py, e.g. runner.max_iters=50')
    cli.add_debug_flag(p)
    args = p.parse_args(argv)
    if args.task == 'drivable':
        from bevstack.demos.drivable import WORK_DIR, run_demo
        return run_demo(run, sys.executable, ROOT, args.work_dir or WORK_DIR, args.cfg_options)
    if args.task in ('semelev', 'indoorbev'):
        demo = importlib.import_module(f'bevstack.demos.{args.task}')
        return demo.run_demo(run, sys.executable, ROOT, args.work_dir or demo.WORK_DIR, args.cfg_options)
    args.work_dir = args.work_dir or 'work_dirs/demo'
    missing = missing_parts()
    if missing:
        print('make demo: cannot run yet; these parts are missing:\n  - ' + '\n  - '.join(missing) +
              '\n`make test` is the command that works until they land.', file=sys.stderr)
        return 2
    t_start = time.time()
    cls, precision, time_bar, threads = host_class()
    print(f'make demo: CPU class {cls}, {threads} threads, precision {precision}; time bar {time_bar:.0f} min',
          flush=True)
    work_dir = os.path.join(ROOT, args.work_dir)
    os.makedirs(work_dir, exist_ok=True)
    log = os.path.join(work_dir, 'demo_log.txt')
    py = sys.executable
    times = {}
    data_root = os.path.join(ROOT, args.data_root)
    if not os.path.isdir(os.path.join(data_root, VERSION)):
        # The demo world: 10 mini scenes x 30 key frames at 352x192 (the tiny config's input is
        # 224x128); its cost is in docs/benchmarks_world.md.
        times['create_data'] = run([py, 'tools/create_data.py', 'synthetic', '--out', data_root,
                                    '--version', VERSION] + list(DEMO_WORLD), log)
    else:
        differs = world_mismatch(data_root)
        if differs:  # the bars and the 20 minutes were measured on the demo's own world
            print(f'make demo: {args.data_root} is not the demo world ({"; ".join(differs)}); training on it '
                  f'anyway. For the demo as measured: rm -rf {args.data_root}', file=sys.stderr)
    # val_interval=0: no evaluation inside training; the test step below scores the final model once
    opts = ['--cfg-options', 'val_interval=0'] + args.cfg_options
    times['train'] = run([py, 'tools/train.py', CONFIG, '--work-dir', work_dir, '--resume', 'auto']
                         + opts, log, on_line=EtaPrinter(t_start))
    ckpt = os.path.join(work_dir, 'latest.pth')
    test_dir = os.path.join(work_dir, 'test')
    trained_cfg = os.path.join(work_dir, 'config.py')  # the merged config the checkpoint came from
    times['test'] = run([py, 'tools/test.py', trained_cfg, ckpt, '--work-dir', test_dir, '--split',
                         'val'], log)
    times['visualize'] = run([py, 'tools/visualize.py', trained_cfg, ckpt, '--split', 'val',
                              '--samples', '0', '1', '2', '--out-dir', os.path.join(work_dir, 'vis')],
                             log)
    with open(os.path.join(test_dir, 'metrics.json')) as f:
        metrics = {k: v for k, v in json.load(f).items() if v is not None}
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    total = time.time() - t_start
    lines, ok = check_targets(metrics)
    in_time = total < time_bar * 60
    summary = dict(total_s=total, steps_s=times, peak_rss_mb_largest_step=peak_mb, metrics=metrics,
                   targets_met=ok, cpu_class=cls, precision=precision, threads=threads,
                   time_bar_min=time_bar, in_time=in_time)
    with open(os.path.join(work_dir, 'demo_summary.json'), 'w') as f:
        json.dump(summary, f, indent=2)
    print(f'\nmake demo: {total / 60:.1f} min in all ({", ".join(f"{k} {v / 60:.1f}" for k, v in times.items())}), '
          f'peak memory of the largest step {peak_mb / 1024:.2f} GB (targets: < {time_bar:.0f} min on {cls}, '
          f'< 6 GB){"" if in_time else "  TIME NOT MET"}')
    print('did the model learn? (synthetic val split)\n' + '\n'.join(lines))
    print(f'outputs: {work_dir} (leaderboard in demo_log.txt, PNGs in vis/, metrics in test/metrics.json)')
    return 0 if ok and in_time and peak_mb < 6 * 1024 else 1


if __name__ == '__main__':
    cli.run(main)
