"""nuScenes detection submissions: load + validate a results JSON, write one, write the summary.

Format (https://www.nuscenes.org/object-detection): ``{"meta": {use_camera, use_lidar, use_radar,
use_map, use_external: bool}, "results": {sample_token: [box, ...]}}``, a box holding
``sample_token, translation (3), size (3, wlh > 0), rotation (4, w x y z), velocity (2),
detection_name, detection_score, attribute_name`` in the global frame.

What the devkit rejects (NaN translation/size/rotation/score, a wrong-length vector, a missing
key, > 500 boxes, unknown names or tokens) is refused with a message naming the file, sample and
field; what it scores but the format forbids (a zero quaternion: yaw 0 as pyquaternion gives;
an infinite translation: dropped by the range filter; a non-bool or missing meta value) is
scored with a warning.  Infinite size/rotation/score/velocity and size <= 0 are refused: the
devkit's metrics for them are NaN/inf or its scale_iou asserts.
"""
from __future__ import annotations

import json
import math
import warnings
from itertools import chain, repeat, tee
from operator import itemgetter, pos
from typing import List, Optional, Tuple

import numpy as np

from bevstack.constants import ATTRIBUTES, DETECTION_CLASSES
from bevstack.errors import BevstackError
from bevstack.geometry import yaw_to_quat

from . import json_io
from .detection.boxes import ATTR_INDEX, CLASS_INDEX, DetBoxes
from .gt_cache import GroundTruth

META_KEYS = ('use_camera', 'use_lidar', 'use_radar', 'use_map', 'use_external')
BOX_KEYS = ('sample_token', 'translation', 'size', 'rotation', 'velocity', 'detection_name',
            'detection_score', 'attribute_name')
_LENGTHS = {'translation': 3, 'size': 3, 'rotation': 4, 'velocity': 2}


class SubmissionError(BevstackError, ValueError):
    """A results file that cannot be scored; the message names the file, sample token and field."""


class SubmissionWarning(UserWarning):
    """A results file the devkit scores although the format forbids part of it."""


def validate_meta(meta, path: str) -> dict:
    """A non-object meta is refused; missing or non-bool values are warned about (the devkit
    passes meta through unread)."""
    if not isinstance(meta, dict):
        raise SubmissionError(f"{path}: 'meta' must be an object with {list(META_KEYS)}, "
                              f'got {type(meta).__name__}')
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        warnings.warn(f"{path}: meta.{missing[0]} is missing (meta needs {list(META_KEYS)}; "
                      f'missing: {missing}); scored anyway, as the devkit does', SubmissionWarning,
                      stacklevel=4)
    for key in META_KEYS:
        if key in meta and not isinstance(meta[key], bool):
            warnings.warn(f'{path}: meta.{key} must be true/false, got {meta[key]!r}; scored '
                          'anyway, as the devkit does', SubmissionWarning, stacklevel=4)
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
        bad = [x for x in v if (math.isinf(x) if key == 'velocity' else
                                math.isnan(x) if key == 'translation' else not math.isfinite(x))]
        if bad:
            return f'{where}.{key} holds a non-finite value {v!r}' + \
                (' (velocity may be NaN, never inf)' if key == 'velocity' else '')
    if any(x <= 0 for x in box['size']):
        return f"{where}.size must be > 0, got {box['size']!r}"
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


def _check_counts(path, results, tokens, max_boxes) -> List[int]:
    entries = list(map(results.__getitem__, tokens))
    if set(map(type, entries)) - {list}:
        tok = next(t for t, e in zip(tokens, entries) if not isinstance(e, list))
        raise SubmissionError(f'{path}: results[{tok!r}] must be a list of boxes')
    counts = list(map(len, entries))
    if counts and max(counts) > max_boxes:
        tok, n = next((t, c) for t, c in zip(tokens, counts) if c > max_boxes)
        raise SubmissionError(f'{path}: sample {tok!r} has {n} boxes; the protocol '
                              f'allows at most {max_boxes} per sample')
    return counts


_VECTORS = itemgetter(*_LENGTHS)
_FIXED = itemgetter('translation', 'size', 'rotation')  # never NaN-marked
_NAN_OF = {json_io.NAN_MARK: math.nan}  # velocity item -> NaN where it is the NaN mark, else itself


def _vectors(flat: list, exact: bool) -> dict:
    """(N, len) float64 column of each vector field, by C-level passes over the boxes (list
    lengths, then the items); TypeError/ValueError when malformed.  ``exact=False``: the NaN
    mark of json_io.load_json_fast in a velocity stands for NaN.

    Every item goes through ``operator.pos`` on its way into ``np.fromiter``: ``np.fromiter``
    alone would read a string ``"1"`` as 1.0 and a null as NaN (numpy's float conversion calls
    ``float()`` and maps None to NaN); unary ``+`` raises TypeError for both (and for a list or
    an object), so a non-number is refused at the cost of one C call per item.  It also makes
    ``len`` safe for the length pass: a string or object of the right length yields strings."""
    n, widths = len(flat), list(_LENGTHS.values())
    lens = np.fromiter(map(len, chain.from_iterable(map(_VECTORS, flat))), np.int64, len(widths) * n)
    if (lens.reshape(n, len(widths)) != widths).any():
        raise ValueError('vector length')
    fixed = np.fromiter(map(pos, chain.from_iterable(chain.from_iterable(map(_FIXED, flat)))),
                        np.float64, sum(widths[:3]) * n).reshape(n, sum(widths[:3]))
    velocity = map(pos, chain.from_iterable(map(itemgetter('velocity'), flat)))
    if not exact:  # the mark is a str, hashable: one dict lookup per item maps it to NaN
        items, again = tee(chain.from_iterable(map(itemgetter('velocity'), flat)))
        velocity = map(pos, map(_NAN_OF.get, items, again))
    out = {k: np.ascontiguousarray(v) for k, v in zip(_LENGTHS, np.split(fixed, np.cumsum(widths[:2]), axis=1))}
    out['velocity'] = np.fromiter(velocity, np.float64, 2 * n).reshape(n, 2)
    return out


def _columns(flat: list, tokens: List[str], counts: List[int], exact: bool):
    """Column arrays of every box (C-level iteration over the parsed dicts); None if malformed."""
    try:
        num = _vectors(flat, exact)
        scores = list(map(itemgetter('detection_score'), flat))
        if set(map(type, scores)) - {float, int}:
            return None
        num['scores'] = np.fromiter(scores, np.float64, len(flat))
        num['labels'] = np.fromiter(map(CLASS_INDEX.__getitem__, map(itemgetter('detection_name'), flat)),
                                    np.int64, len(flat))
        num['attrs'] = np.fromiter(map(ATTR_INDEX.__getitem__, map(itemgetter('attribute_name'), flat)),
                                   np.int64, len(flat))
        if list(map(itemgetter('sample_token'), flat)) != list(chain.from_iterable(map(repeat, tokens, counts))):
            return None
    except (KeyError, TypeError, ValueError):
        return None
    return num


def _values_ok(num: dict) -> bool:
    return bool(not np.isnan(num['translation']).any() and np.isfinite(num['size']).all()
                and np.isfinite(num['rotation']).all() and np.isfinite(num['scores']).all()
                and not np.isinf(num['velocity']).any() and (num['size'] > 0).all())


def _warn_scored(path: str, num: dict, flat_tokens) -> None:
    """Warn about what the devkit scores although the format forbids it (tokens named)."""
    for what, bad in (('the zero quaternion (scored as yaw 0, as the devkit does)',
                       np.einsum('ij,ij->i', num['rotation'], num['rotation']) == 0),
                      ('an infinite translation (dropped by the range filter, as the devkit does)',
                       np.isinf(num['translation']).any(1))):
        if bad.any():
            toks = sorted(set(flat_tokens(np.flatnonzero(bad))))
            warnings.warn(f'{path}: {int(bad.sum())} boxes have {what}, in samples '
                          f'{toks[:5]}' + (f' and {len(toks) - 5} more' if len(toks) > 5 else ''),
                          SubmissionWarning, stacklevel=4)


def parse_results(results: dict, tokens: List[str], gt: GroundTruth, max_boxes: int,
                  path: str = '<results>', exact: bool = True) -> DetBoxes:
    """Validated column arrays of the boxes of ``tokens`` (in that order); ``exact=False``:
    ``[]`` in a velocity stands for NaN (see json_io.load_json_fast)."""
    counts = _check_counts(path, results, tokens, max_boxes)
    flat = list(chain.from_iterable(map(results.__getitem__, tokens)))
    num = _columns(flat, tokens, counts, exact)
    if num is None or not _values_ok(num):
        raise _first_error(path, tokens, results, 'malformed boxes')
    sample_idx = np.repeat(np.array([gt.token_index[t] for t in tokens], dtype=np.int64), counts)
    _warn_scored(path, num, lambda rows: [gt.sample_tokens[i] for i in sample_idx[rows]])
    num_pts = None  # optional; the devkit drops predictions with num_pts == 0
    if sum(map(len, flat)) != len(BOX_KEYS) * len(flat):
        num_pts = np.fromiter(map(lambda b: b.get('num_pts', -1), flat), np.int64, len(flat))
    return DetBoxes.from_quaternions(sample_idx, num['labels'], num['translation'], num['size'],
                                     num['rotation'], num['velocity'], num['attrs'], num['scores'],
                                     num_pts)


def load_submission(path: str, gt: GroundTruth, max_boxes: int = 500) -> Tuple[DetBoxes, dict]:
    """Read and validate a results JSON against the split -> (predictions, meta).

    The GC stays paused until the parsed file is freed: re-enabled while it is alive, the next
    collection would traverse its millions of objects."""
    with json_io.gc_paused():
        try:
            data, exact = json_io.load_json_fast(path)
        except json_io.JSONDecodeError as err:
            raise SubmissionError(f'{path}: not valid JSON ({err})') from None
        try:
            out = _validate(path, data, gt, max_boxes, exact)
        except SubmissionError:
            if exact:
                raise
            out = None
        del data
        if out is None:  # NaN literals were read as []: explain on the stdlib's exact reading
            out = _validate(path, json_io.load_json(path, fast=False), gt, max_boxes, True)
    return out


def _validate(path, data, gt, max_boxes, exact):
    if not isinstance(data, dict) or 'results' not in data:
        raise SubmissionError(f"{path}: no 'results' field (the nuScenes detection format is "
                              "{'meta': {...}, 'results': {sample_token: [boxes]}})")
    if 'meta' not in data:
        raise SubmissionError(f"{path}: no 'meta' field (needs {list(META_KEYS)})")
    meta = validate_meta(data['meta'], path)
    tokens = check_tokens(path, data['results'], gt)
    return parse_results(data['results'], tokens, gt, max_boxes, path, exact), meta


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
