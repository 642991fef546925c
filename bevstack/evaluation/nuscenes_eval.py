"""File-to-metrics path: results JSON + dataroot -> metrics_summary.json (tools/eval_nuscenes.py)."""
from __future__ import annotations

import os
import time
from typing import Dict, Optional, Tuple

from .detection import DetectionProtocol, DetectionResult, evaluate_detection
from .detection.filters import filter_mask
from .gt_cache import load_ground_truth
from .submission import load_submission, write_metrics_summary


def evaluate_submission(result_path: str, dataroot: str, version: str, eval_set: str,
                        cache_dir: Optional[str] = None, protocol: DetectionProtocol = None,
                        keep_curves: bool = False) -> Tuple[DetectionResult, dict, Dict[str, float]]:
    """Score one submission; returns the result, its meta and the time of each stage (s)."""
    protocol = protocol or DetectionProtocol()
    times = {}
    t0 = time.perf_counter()
    gt = load_ground_truth(dataroot, version, eval_set, cache_dir)
    times['gt'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pred, meta = load_submission(result_path, gt, protocol.max_boxes_per_sample)
    times['load_predictions'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    gt_boxes = gt.filtered(protocol)
    pred = pred.take(filter_mask(pred, gt.ego_xyz, gt.racks, protocol))
    times['filter'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = evaluate_detection(gt_boxes, pred, protocol, keep_curves=keep_curves)
    times['metrics'] = time.perf_counter() - t0
    return result, meta, times


def format_detection_table(result: DetectionResult) -> str:
    """The devkit's printout: summary lines then the per-class table."""
    s = result.summary()
    lines = [f"mAP: {s['mean_ap']:.4f}"]
    short = {'trans_err': 'mATE', 'scale_err': 'mASE', 'orient_err': 'mAOE', 'vel_err': 'mAVE',
             'attr_err': 'mAAE'}
    lines += [f'{short[k]}: {v:.4f}' for k, v in s['tp_errors'].items()]
    lines += [f"NDS: {s['nd_score']:.4f}", '', 'Per-class results:',
              '%-20s\t%-6s\t%-6s\t%-6s\t%-6s\t%-6s\t%-6s' % ('Object Class', 'AP', 'ATE', 'ASE',
                                                           'AOE', 'AVE', 'AAE')]
    for c, ap in s['mean_dist_aps'].items():
        e = s['label_tp_errors'][c]
        lines.append('%-20s\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f\t%-6.3f' % (
            c, ap, e['trans_err'], e['scale_err'], e['orient_err'], e['vel_err'], e['attr_err']))
    return '\n'.join(lines)


def run_eval(result_path: str, dataroot: str, version: str, eval_set: str, output_dir: str,
             cache_dir: Optional[str] = None, details: bool = True, verbose: bool = True,
             plot: bool = False) -> dict:
    """Evaluate and write metrics_summary.json (+ metrics_details.json, pr_curves.png)."""
    result, meta, times = evaluate_submission(result_path, dataroot, version, eval_set, cache_dir,
                                              keep_curves=details or plot)
    summary = result.summary(meta)
    write_metrics_summary(output_dir, summary, result.details() if details else None)
    if plot:
        from .detection.plots import plot_pr_curves
        plot_pr_curves(result, os.path.join(output_dir, 'pr_curves.png'))
    if verbose:
        print(format_detection_table(result))
        print('Stage times (s): ' + ', '.join(f'{k} {v:.2f}' for k, v in times.items()))
    return summary
