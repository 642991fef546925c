"""Compare two ``tools/test.py`` output folders: every metrics.json key and the saved predictions.

    python tools/compare_test_outputs.py WORK_DIR_A WORK_DIR_B [--tol 1e-6]

Prints each key's two values and their absolute difference, the largest difference over the keys and
over the arrays of ``predictions/motion.npz`` and ``map.npz``, whether ``det_results.json`` is equal,
and exits 1 when any difference is above ``--tol``.
"""
import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402


def _metric_diffs(a: dict, b: dict) -> dict:
    if set(a) != set(b):
        raise SystemExit(f'metrics.json keys differ: {sorted(set(a) ^ set(b))}')
    out = {}
    for key in sorted(a):
        x, y = a[key], b[key]
        numeric = isinstance(x, (int, float)) and isinstance(y, (int, float))
        out[key] = abs(float(x) - float(y)) if numeric else (0.0 if x == y else float('inf'))
    return out


def _array_diff(path_a: str, path_b: str) -> float:
    za, zb = np.load(path_a, allow_pickle=False), np.load(path_b, allow_pickle=False)
    if za.files != zb.files:
        raise SystemExit(f'{path_a} and {path_b} hold different arrays: {za.files} vs {zb.files}')
    worst = 0.0
    for key in za.files:
        x, y = za[key], zb[key]
        if x.shape != y.shape:
            return float('inf')
        if x.size and x.dtype.kind in 'fiub':
            worst = max(worst, float(np.nanmax(np.abs(x.astype(np.float64) - y.astype(np.float64)))))
    return worst


@tool_main
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=epilog('python tools/compare_test_outputs.py work_dirs/before/test work_dirs/after/test')
                                + '\n(this tool exits 1 when the two folders differ by more than --tol)')
    p.add_argument('a', help='a tools/test.py --work-dir (metrics.json, predictions/)')
    p.add_argument('b', help='the other one')
    p.add_argument('--tol', type=float, default=1e-6, help='largest allowed absolute difference (default 1e-6)')
    add_debug_flag(p)
    args = p.parse_args(argv)
    with open(os.path.join(args.a, 'metrics.json')) as fa, open(os.path.join(args.b, 'metrics.json')) as fb:
        ma, mb = json.load(fa), json.load(fb)
    diffs = _metric_diffs(ma, mb)
    for key, d in diffs.items():
        print(f'{key:42s} {ma[key]!s:>24} {mb[key]!s:>24} {d:.3g}')
    worst = max(diffs.values(), default=0.0)
    print(f'{len(diffs)} keys, max abs difference {worst:.3g}')
    for name in ('motion.npz', 'map.npz'):
        pa, pb = (os.path.join(d, 'predictions', name) for d in (args.a, args.b))
        if os.path.exists(pa) and os.path.exists(pb):
            d = _array_diff(pa, pb)
            print(f'predictions/{name}: max abs difference {d:.3g}')
            worst = max(worst, d)
    da, db = (os.path.join(d, 'predictions', 'det_results.json') for d in (args.a, args.b))
    if os.path.exists(da) and os.path.exists(db):
        with open(da) as fa, open(db) as fb:
            same = json.load(fa) == json.load(fb)
        print(f'predictions/det_results.json equal: {same}')
        worst = worst if same else float('inf')
    return 0 if worst <= args.tol else 1


if __name__ == '__main__':
    run(main)
