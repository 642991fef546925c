"""Saved predictions of tools/test.py, so tools/evaluate.py can re-score without inference.

Layout under ``<work_dir>/predictions/`` (documented in docs/evaluation.md):

* ``det_results.json`` -- the nuScenes submission (global frame); ``det_source.json`` --
  ``{"data_root", "version", "eval_set"}`` telling where its GT lives.
* ``map.npz`` -- ``classes`` (str array), ``tokens`` (S,), ``pred`` (S, N_map, H, W) uint8
  probabilities quantised as round(255 p), ``gt`` (S, N_map, H, W) 0/1 uint8 packed with
  np.packbits along the last axis, ``gt_width`` (W).
* ``motion.npz`` -- ragged per-sample arrays flattened with offsets: ``tokens`` (S,),
  ``pred_offsets``/``gt_offsets`` (S + 1,), ``pred_boxes`` (K, 9) ego, ``pred_labels``,
  ``pred_scores``, ``pred_trajs`` (K, n_modes, T, 2), ``pred_traj_scores`` (K, n_modes),
  ``gt_boxes`` (M, 9), ``gt_labels``, ``gt_traj`` (M, T, 2), ``gt_traj_mask`` (M, T) bool;
  where the samples' meta gave them, ``locations`` (S,) and ``ego2global`` (S, 4, 4).
"""
from __future__ import annotations

import json
import os
import os.path as osp
from typing import Dict, List, Optional

import numpy as np

from ..errors import BevstackError
from .map_seg import quantize_probs

PRED_DIR = 'predictions'
MOTION_PRED = ('boxes', 'labels', 'scores', 'trajs', 'traj_scores')
MOTION_GT = ('gt_boxes', 'gt_labels', 'gt_traj', 'gt_traj_mask')


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, 'detach') else np.asarray(x)


class PredictionRecorder:
    """Collects per-sample predictions and their GT with the metric interface (process/reset)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self.predictions: List[dict] = []
        self.gts: List[dict] = []

    def process(self, batch: dict, predictions: List[dict]) -> None:
        metas = batch.get('metas') or [batch.get('meta')]
        for i, pred in enumerate(predictions):
            self.predictions.append({k: _np(v) if k != 'sample_token' else v for k, v in pred.items()})
            gt = {'sample_token': pred.get('sample_token') or metas[i]['sample_token']}
            meta = metas[i] if i < len(metas) and metas[i] else {}
            if 'location' in meta and 'ego2global' in meta:  # for the off-road rate
                gt['location'], gt['ego2global'] = str(meta['location']), np.asarray(meta['ego2global'])
            for key in ('gt_map',) + MOTION_GT:
                if key in batch:
                    gt[key] = _np(batch[key][i])
            self.gts.append(gt)


def _save_map(path, predictions, gts) -> Optional[str]:
    rows = [(p, g) for p, g in zip(predictions, gts) if 'map_probs' in p and 'gt_map' in g]
    if not rows:
        return None
    from bevstack.constants import MAP_CLASSES
    pred = np.stack([quantize_probs(p['map_probs']) for p, _ in rows])
    gt = np.stack([g['gt_map'].astype(np.uint8) for _, g in rows])
    np.savez_compressed(path, classes=np.array(MAP_CLASSES), tokens=np.array([g['sample_token'] for _, g in rows]),
                        pred=pred, gt=np.packbits(gt, axis=-1), gt_width=np.array(gt.shape[-1]))
    return path


def _save_motion(path, predictions, gts) -> Optional[str]:
    rows = [(p, g) for p, g in zip(predictions, gts)
            if all(k in p for k in MOTION_PRED) and all(k in g for k in MOTION_GT)]
    if not rows:
        return None
    out = {'tokens': np.array([g['sample_token'] for _, g in rows])}
    out['pred_offsets'] = np.r_[0, np.cumsum([len(p['scores']) for p, _ in rows])]
    out['gt_offsets'] = np.r_[0, np.cumsum([len(g['gt_labels']) for _, g in rows])]
    for k in MOTION_PRED:
        out[f'pred_{k}'] = np.concatenate([np.asarray(p[k]) for p, _ in rows])
    for k in MOTION_GT:
        out[k] = np.concatenate([np.asarray(g[k]) for _, g in rows])
    if all('location' in g and 'ego2global' in g for _, g in rows):
        out['locations'] = np.array([g['location'] for _, g in rows])
        out['ego2global'] = np.stack([np.asarray(g['ego2global'], np.float64) for _, g in rows])
    np.savez_compressed(path, **out)
    return path


def save_predictions(work_dir: str, predictions: List[dict], gts: Optional[List[dict]] = None,
                     det_metric=None) -> Dict[str, str]:
    """Write the saved-prediction files; returns {'det'|'map'|'motion': path} of those written.

    ``predictions``: per-sample prediction dicts (batch contract); ``gts``: matching per-sample
    GT dicts (``sample_token``, ``gt_map``, ``gt_boxes``, ``gt_labels``, ``gt_traj``,
    ``gt_traj_mask``), e.g. ``PredictionRecorder.gts``; ``det_metric``: a processed
    NuScenesDetectionMetric whose ``format_results`` writes the submission.
    """
    out_dir = osp.join(work_dir, PRED_DIR)
    os.makedirs(out_dir, exist_ok=True)
    gts = gts or [{'sample_token': p.get('sample_token')} for p in predictions]
    if len(gts) != len(predictions):
        raise ValueError(f'{len(predictions)} predictions but {len(gts)} GT records')
    written = {}
    if det_metric is not None:
        written['det'] = det_metric.format_results(osp.join(out_dir, 'det_results.json'))
        with open(osp.join(out_dir, 'det_source.json'), 'w') as f:
            json.dump({'data_root': det_metric.data_root, 'version': det_metric.version,
                       'eval_set': det_metric.eval_set}, f)
    for name, fn in (('map', _save_map), ('motion', _save_motion)):
        path = fn(osp.join(out_dir, f'{name}.npz'), predictions, gts)
        if path:
            written[name] = path
    return written


class SavedPredictionError(BevstackError, ValueError):
    """A saved prediction file that is missing keys or has inconsistent shapes."""


def _require(z, path, keys):
    missing = [k for k in keys if k not in z.files]
    if missing:
        raise SavedPredictionError(f'{path}: missing arrays {missing} (see docs/evaluation.md)')


def load_map_predictions(path: str):
    """-> (classes, tokens, pred uint8 (S, N, H, W), gt uint8 0/1 (S, N, H, W))."""
    with np.load(path, allow_pickle=False) as z:
        _require(z, path, ('classes', 'tokens', 'pred', 'gt', 'gt_width'))
        pred, width = z['pred'], int(z['gt_width'])
        gt = np.unpackbits(z['gt'], axis=-1)[..., :width]
        classes, tokens = z['classes'].tolist(), z['tokens'].tolist()
    if pred.dtype != np.uint8 or pred.ndim != 4 or pred.shape != gt.shape or \
            pred.shape[1] != len(classes) or pred.shape[0] != len(tokens):
        raise SavedPredictionError(f'{path}: pred {pred.shape} {pred.dtype} / gt {gt.shape} / '
                                   f'{len(classes)} classes / {len(tokens)} tokens are inconsistent')
    return classes, tokens, pred, gt


def load_motion_predictions(path: str):
    """-> list of (gt dict, pred dict) per sample, as MotionMetric.add takes them."""
    with np.load(path, allow_pickle=False) as z:
        keys = ['tokens', 'pred_offsets', 'gt_offsets'] + [f'pred_{k}' for k in MOTION_PRED] + list(MOTION_GT)
        _require(z, path, keys)
        d = {k: z[k] for k in keys + [k for k in ('locations', 'ego2global') if k in z.files]}
    po, go = d['pred_offsets'], d['gt_offsets']
    n = len(d['tokens'])
    if len(po) != n + 1 or len(go) != n + 1 or po[-1] != len(d['pred_scores']) or go[-1] != len(d['gt_labels']):
        raise SavedPredictionError(f'{path}: offsets do not match the arrays')
    out = []
    for s in range(n):
        p = {k: d[f'pred_{k}'][po[s]:po[s + 1]] for k in MOTION_PRED}
        g = {'boxes': d['gt_boxes'][go[s]:go[s + 1]], 'labels': d['gt_labels'][go[s]:go[s + 1]],
             'traj': d['gt_traj'][go[s]:go[s + 1]], 'traj_mask': d['gt_traj_mask'][go[s]:go[s + 1]]}
        if 'locations' in d:
            g['meta'] = {'location': str(d['locations'][s]), 'ego2global': d['ego2global'][s]}
        out.append((g, p))
    return out


def load_predictions(work_dir: str) -> Dict[str, object]:
    """Find and validate what save_predictions wrote: {'det': (results path, source dict),
    'map': load_map_predictions(...), 'motion': load_motion_predictions(...)} (present ones)."""
    d = osp.join(work_dir, PRED_DIR)
    if not osp.isdir(d):
        raise FileNotFoundError(f'{d} does not exist: run tools/test.py with --work-dir {work_dir} '
                                'first, or pass the prediction files explicitly')
    out = {}
    det = osp.join(d, 'det_results.json')
    if osp.isfile(det):
        src = osp.join(d, 'det_source.json')
        if not osp.isfile(src):
            raise SavedPredictionError(f'{src} is missing (data_root / version / eval_set of {det})')
        with open(src) as f:
            out['det'] = (det, json.load(f))
    if osp.isfile(osp.join(d, 'map.npz')):
        out['map'] = load_map_predictions(osp.join(d, 'map.npz'))
    if osp.isfile(osp.join(d, 'motion.npz')):
        out['motion'] = load_motion_predictions(osp.join(d, 'motion.npz'))
    if not out:
        raise FileNotFoundError(f'{d} holds no det_results.json, map.npz or motion.npz')
    return out
