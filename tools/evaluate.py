"""Re-run every metric on the predictions tools/test.py saved -- no inference, seconds.

    python tools/evaluate.py --work-dir DIR [--eval det map motion]
        [--map-threshold 0.5] [--map-protocol threshold|argmax] [--map-sweep 0.35 0.4 ...]
        [--motion-score-thresh 0.0] [--cache-dir C]
    python tools/evaluate.py --det-results R.json --dataroot D --version V --eval-set S \
        [--map-file map.npz] [--motion-file motion.npz] --out metrics.json

Writes metrics.json (DIR/metrics.json or --out) and prints the leaderboard tables.
Formats of the saved files: docs/evaluation.md.
"""
import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402
from bevstack.errors import UsageError  # noqa: E402
from bevstack.evaluation.leaderboard import format_leaderboard  # noqa: E402
from bevstack.evaluation.predictions_io import (load_map_predictions, load_motion_predictions,  # noqa: E402
                                                load_predictions)
from bevstack.evaluation.rescore import rescore_det, rescore_map, rescore_motion  # noqa: E402


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter,
                                 epilog=epilog('python tools/evaluate.py --work-dir work_dirs/x/test --eval map '
                                               '--map-threshold 0.4'))
    ap.add_argument('--work-dir', help='the --work-dir given to tools/test.py')
    ap.add_argument('--eval', nargs='+', choices=('det', 'map', 'motion'), default=None,
                    help='tasks to score (default: every task with saved predictions)')
    ap.add_argument('--det-results', help='a nuScenes submission JSON to score (needs --dataroot, --version, --eval-set)')
    ap.add_argument('--dataroot', help='nuScenes-format root of the GT of --det-results')
    ap.add_argument('--version', help='table folder of --dataroot, e.g. v1.0-mini')
    ap.add_argument('--eval-set', help='split of --det-results, e.g. mini_val')
    ap.add_argument('--map-file', help='saved map predictions (map.npz, docs/evaluation.md)')
    ap.add_argument('--motion-file', help='saved motion predictions (motion.npz)')
    ap.add_argument('--cache-dir', default=None, help='GT cache folder (default: DATAROOT/.bevstack_cache)')
    ap.add_argument('--map-threshold', type=float, default=0.5, help='probability threshold of a map cell (0.5)')
    ap.add_argument('--map-protocol', choices=('threshold', 'argmax'), default='threshold',
                    help='threshold each class, or argmax over classes')
    ap.add_argument('--map-sweep', type=float, nargs='*', default=(), help='also report IoU at these thresholds')
    ap.add_argument('--motion-score-thresh', type=float, default=0.0,
                    help='score a predicted agent only above this detection score')
    ap.add_argument('--out', help='metrics.json path (default: WORK_DIR/metrics.json)')
    add_debug_flag(ap)
    return ap.parse_args(argv)


def gather(args) -> dict:
    saved = load_predictions(args.work_dir) if args.work_dir else {}
    if args.det_results:
        if not (args.dataroot and args.version and args.eval_set):
            raise UsageError('--det-results needs --dataroot, --version and --eval-set')
        saved['det'] = (args.det_results, {'data_root': args.dataroot, 'version': args.version,
                                           'eval_set': args.eval_set})
    if args.map_file:
        saved['map'] = load_map_predictions(args.map_file)
    if args.motion_file:
        saved['motion'] = load_motion_predictions(args.motion_file)
    if not saved:
        raise UsageError('give --work-dir or explicit prediction files')
    return saved


@tool_main
def main(argv=None):
    args = parse_args(argv)
    saved = gather(args)
    tasks = args.eval or [t for t in ('det', 'map', 'motion') if t in saved]
    missing = [t for t in tasks if t not in saved]
    if missing:
        raise UsageError(f'no saved predictions for {missing} (found: {sorted(saved)})')
    metrics = {}
    if 'det' in tasks:
        metrics.update(rescore_det(*saved['det'], cache_dir=args.cache_dir))
    if 'map' in tasks:
        metrics.update(rescore_map(saved['map'], args.map_threshold, args.map_protocol, args.map_sweep))
    if 'motion' in tasks:
        metrics.update(rescore_motion(saved['motion'], score_thresh=args.motion_score_thresh,
                                      map_root=args.dataroot or saved.get('det', (0, {}))[1].get('data_root')))
    out = args.out or os.path.join(args.work_dir or '.', 'metrics.json')
    with open(out, 'w') as f:
        json.dump(metrics, f, indent=2)
    print(format_leaderboard(metrics))
    print(f'\nmetrics written to {out}')
    return metrics


if __name__ == '__main__':
    run(main)
