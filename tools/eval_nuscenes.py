"""Evaluate a nuScenes detection submission (the devkit CLI's meaning; speed: docs/benchmarks_eval.md).

    python tools/eval_nuscenes.py RESULT_JSON --dataroot D --version V --eval-set S \
        --output-dir O [--cache-dir C]

Writes O/metrics_summary.json (devkit schema) and O/metrics_details.json.  The split's ground
truth is cached on first use (in D/.bevstack_cache or --cache-dir), keyed by the tables' stats.
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.evaluation.nuscenes_eval import run_eval  # noqa: E402
from bevstack.evaluation.submission import SubmissionError  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument('result_path', help='the submission JSON')
    ap.add_argument('--dataroot', required=True)
    ap.add_argument('--version', default='v1.0-trainval')
    ap.add_argument('--eval-set', '--eval_set', default='val', dest='eval_set')
    ap.add_argument('--output-dir', '--output_dir', required=True, dest='output_dir')
    ap.add_argument('--cache-dir', default=None, help='GT cache folder (default: DATAROOT/.bevstack_cache)')
    ap.add_argument('--no-details', action='store_true', help='skip metrics_details.json')
    ap.add_argument('--plot', action='store_true', help='also write OUTPUT_DIR/pr_curves.png')
    args = ap.parse_args(argv)
    try:
        run_eval(args.result_path, args.dataroot, args.version, args.eval_set, args.output_dir,
                 args.cache_dir, details=not args.no_details, plot=args.plot)
    except (SubmissionError, FileNotFoundError, ValueError) as err:
        sys.exit(f'error: {err}')


if __name__ == '__main__':
    main()
