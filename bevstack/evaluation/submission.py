"""nuScenes detection submissions: load + validate a results JSON, write one, write the summary.

Format (https://www.nuscenes.org/object-detection): ``{"meta": {use_camera, use_lidar, use_radar,
use_map, use_external: bool}, "results": {sample_token: [box, ...]}}``, a box holding
``sample_token, translation (3), size (3, wlh > 0), rotation (4, w x y z), velocity (2),
detection_name, detection_score, attribute_name`` in the global frame.  Every value must be
finite except velocity, which may be NaN (the devkit then leaves that box out of AVE).
"""
from __future__ import annotations

import contextlib
import gc
import json
import math
import warnings
from operator import itemgetter
from typing import List, Optional, Tuple

import numpy as np

from bevstack.constants import ATTRIBUTES, DETECTION_CLASSES
from bevstack.geometry import yaw_to_quat

from .detection.boxes import ATTR_INDEX, CLASS_INDEX, DetBoxes
from .gt_cache import GroundTruth

META_KEYS = ('use_camera', 'use_lidar', 'use_radar', 'use_map', 'use_external')
BOX_KEYS = ('sample_token', 'translation', 'size', 'rotation', 'velocity', 'detection_name',
            'detection_score', 'attribute_name')
_LENGTHS = {'translation': 3, 'size': 3, 'rotation': 4, 'velocity': 2}


class SubmissionError(ValueError):
    """A results file that cannot be scored; the message names the file, sample token and field."""


def validate_meta(meta, path: str) -> dict:
    if not isinstance(meta, dict):
        raise SubmissionError(f"{path}: 'meta' must be an object with {list(META_KEYS)}, "
                              f'got {type(meta).__name__}')
    for key in META_KEYS:
        if key not in meta:
            raise SubmissionError(f"{path}: meta.{key} is missing (meta needs {list(META_KEYS)})")
        if not isinstance(meta[key], bool):
            raise SubmissionError(f'{path}: meta.{key} must be true/false, got {meta[key]!r}')
    return meta


def _explain_box(path: str, token: str, k: int, box) -> Optional[str]:
    """Find what is wrong with one box (slow path, called only after a vectorised check fails)."""
    where = f'{path}: results[{token!r}][{k}]'
    if not isinstance(box, dict):
        return f'{where} must be an object, got {type(box).__name__}'
    for key in BOX_KEYS:
        if key not in box:
            return f'{where} has no {key!r} (a box needs {list(BOX_KEYS)})'
    if box['sample_token'] != token:
        return f"{where}.sample_token is {box['sample_token']!r}, expected the key {token!r}"
    for key, n in _LENGTHS.items():
        v = box[key]
        if not isinstance(v, (list, tuple)) or len(v) != n or \
                not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return f'{where}.{key} must be {n} numbers, got {v!r}'
        bad = [x for x in v if not math.isfinite(x) and not (key == 'velocity' and math.isnan(x))]
        if bad:
            return f'{where}.{key} holds a non-finite value {v!r}' + \
                (' (velocity may be NaN, never inf)' if key == 'velocity' else '')
    if any(x <= 0 for x in box['size']):
        return f"{where}.size must be > 0, got {box['size']!r}"
    if sum(x * x for x in box['rotation']) == 0:
        return f'{where}.rotation is the zero quaternion'
    s = box['detection_score']
    if not isinstance(s, (int, float)) or isinstance(s, bool) or not math.isfinite(s):
        return f'{where}.detection_score must be a finite number, got {s!r}'
    if box['detection_name'] not in CLASS_INDEX:
        return f"{where}.detection_name {box['detection_name']!r} is not one of {list(DETECTION_CLASSES)}"
    if box['attribute_name'] not in ATTR_INDEX:
        return (f"{where}.attribute_name {box['attribute_name']!r} is not '' or one of "
                f'{list(ATTRIBUTES)}')
    return None


def _first_error(path, tokens, results, default):
    for tok in tokens:
        for k, box in enumerate(results[tok]):
            msg = _explain_box(path, tok, k, box)
            if msg:
                return SubmissionError(msg)
    return SubmissionError(f'{path}: {default}')


def check_tokens(path: str, results: dict, gt: GroundTruth) -> List[str]:
    """Sample tokens to score, in the order the devkit walks them; errors name the token."""
    if not isinstance(results, dict):
        raise SubmissionError(f"{path}: 'results' must be an object sample_token -> list of boxes")
    known = set(gt.all_sample_tokens)
    unknown = [t for t in results if t not in known]
    if unknown:
        raise SubmissionError(f'{path}: sample token {unknown[0]!r} (and {len(unknown) - 1} more) '
                              f'is not a sample of {gt.version}')
    missing = [t for t in gt.sample_tokens if t not in results]
    if missing:
        raise SubmissionError(
            f"{path}: sample token {missing[0]!r} of split '{gt.split}' is missing (and "
            f'{len(missing) - 1} more); give every sample of the split, [] when it has no boxes')
    if gt.predefined_split:
        other = [t for t in results if t not in gt.token_index]
        if other:
            raise SubmissionError(f"{path}: sample token {other[0]!r} (and {len(other) - 1} more) "
                                  f"is not in split '{gt.split}'")
        return list(results)
    extra = len(results) - len(gt.sample_tokens)
    if extra:  # the devkit keeps only the custom split's samples, in the split's order
        warnings.warn(f"{path}: {extra} sample tokens outside split '{gt.split}' are ignored")
    return list(gt.sample_tokens)


def parse_results(results: dict, tokens: List[str], gt: GroundTruth, max_boxes: int,
                  path: str = '<results>') -> DetBoxes:
    """Validated column arrays of the boxes of ``tokens`` (in that order)."""
    counts = []
    for tok in tokens:
        boxes = results[tok]
        if not isinstance(boxes, list):
            raise SubmissionError(f'{path}: results[{tok!r}] must be a list of boxes')
        if len(boxes) > max_boxes:
            raise SubmissionError(f'{path}: sample {tok!r} has {len(boxes)} boxes; the protocol '
                                  f'allows at most {max_boxes} per sample')
        counts.append(len(boxes))
    flat = [b for tok in tokens for b in results[tok]]
    try:
        cols = {k: [b[k] for b in flat] for k in ('sample_token', 'detection_name',
                                                  'detection_score', 'attribute_name')}
        # Exact lengths of three fields; the (N, 12) concatenation then fixes the fourth.
        for k in ('translation', 'size', 'rotation'):
            if set(map(len, map(itemgetter(k), flat))) - {_LENGTHS[k]}:
                raise ValueError(k)
        vec = np.array([b['translation'] + b['size'] + b['rotation'] + b['velocity'] for b in flat],
                       dtype=np.float64).reshape(len(flat), 12)
        num = dict(zip(_LENGTHS, np.split(vec, [3, 6, 10], axis=1)))
        scores = np.array(cols['detection_score'], dtype=np.float64)
        labels = np.array([CLASS_INDEX[n] for n in cols['detection_name']], dtype=np.int64)
        attrs = np.array([ATTR_INDEX[n] for n in cols['attribute_name']], dtype=np.int64)
        own = np.repeat(np.array(tokens, dtype=object), counts)
        ok = bool(len(flat) == 0 or np.all(np.array(cols['sample_token'], dtype=object) == own))
    except (KeyError, TypeError, ValueError):
        ok = False
    if ok:
        finite = [np.isfinite(num[k]).all() for k in ('translation', 'size', 'rotation')]
        ok = (all(finite) and np.isfinite(scores).all() and not np.isinf(num['velocity']).any()
              and (num['size'] > 0).all() and (np.abs(num['rotation']).sum(1) > 0).all())
        ok = ok and not any(type(s) is bool for s in cols['detection_score'])
    if not ok:
        raise _first_error(path, tokens, results, 'malformed boxes')
    num_pts = np.array([b.get('num_pts', -1) for b in flat], dtype=np.int64) \
        if any('num_pts' in b for b in flat) else None  # optional; the devkit drops num_pts == 0
    sample_idx = np.repeat(np.array([gt.token_index[t] for t in tokens], dtype=np.int64), counts)
    return DetBoxes.from_quaternions(sample_idx, labels, num['translation'], num['size'],
                                     num['rotation'], num['velocity'], attrs, scores, num_pts)


@contextlib.contextmanager
def gc_paused():
    """Pause the cyclic garbage collector: JSON parsing makes millions of objects, none cyclic,
    and each collection would traverse all of them (about half of json.load's time)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def load_submission(path: str, gt: GroundTruth, max_boxes: int = 500) -> Tuple[DetBoxes, dict]:
    """Read and validate a results JSON against the split -> (predictions, meta)."""
    with gc_paused():
        return _load_submission(path, gt, max_boxes)


def _load_submission(path, gt, max_boxes):
    try:
        with open(path) as f:
            data = json.load(f)
    except json.JSONDecodeError as err:
        raise SubmissionError(f'{path}: not valid JSON ({err})') from None
    if not isinstance(data, dict) or 'results' not in data:
        raise SubmissionError(f"{path}: no 'results' field (the nuScenes detection format is "
                              "{'meta': {...}, 'results': {sample_token: [boxes]}})")
    if 'meta' not in data:
        raise SubmissionError(f"{path}: no 'meta' field (needs {list(META_KEYS)})")
    meta = validate_meta(data['meta'], path)
    tokens = check_tokens(path, data['results'], gt)
    return parse_results(data['results'], tokens, gt, max_boxes, path), meta


# ----------------------------------------------------------------------------- writing
def boxes_to_results(boxes: DetBoxes, sample_tokens: List[str], all_tokens: List[str]) -> dict:
    """Submission ``results`` dict from global-frame DetBoxes (every token of all_tokens present)."""
    results = {t: [] for t in all_tokens}
    quat = yaw_to_quat(boxes.yaw)
    names, attr_names = list(DETECTION_CLASSES), list(ATTRIBUTES) + ['']
    for i in range(len(boxes)):  # serialisation: one dict per box is the format itself
        tok = sample_tokens[boxes.sample_idx[i]]
        results[tok].append({
            'sample_token': tok, 'translation': boxes.translation[i].tolist(),
            'size': boxes.size[i].tolist(), 'rotation': quat[i].tolist(),
            'velocity': boxes.velocity[i].tolist(), 'detection_name': names[boxes.labels[i]],
            'detection_score': float(boxes.scores[i]), 'attribute_name': attr_names[boxes.attrs[i]]})
    return results


def default_meta() -> dict:
    return {'use_camera': True, 'use_lidar': False, 'use_radar': False, 'use_map': False,
            'use_external': False}


def write_submission(path: str, results: dict, meta: Optional[dict] = None) -> None:
    with open(path, 'w') as f:
        json.dump({'meta': meta or default_meta(), 'results': results}, f)


def write_metrics_summary(out_dir: str, summary: dict, details: Optional[dict] = None) -> str:
    """metrics_summary.json (and metrics_details.json) in the devkit's schema (NaN literals)."""
    import os
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, 'metrics_summary.json')
    with open(path, 'w') as f:
        json.dump(summary, f, indent=2)
    if details is not None:
        with open(os.path.join(out_dir, 'metrics_details.json'), 'w') as f:
            json.dump(details, f, indent=2)
    return path
