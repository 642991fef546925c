"""``NuScenesDetectionMetric``: the engine's detection metric (process batches, compute NDS/mAP)."""
from __future__ import annotations

import warnings
from typing import Dict, List, Optional

import numpy as np

from bevstack.constants import DEFAULT_ATTRIBUTE, DETECTION_CLASSES
from bevstack.geometry import boxes_transform
from bevstack.registry import METRICS

from .detection import DetBoxes, DetectionProtocol, evaluate_detection
from .detection.boxes import ATTR_INDEX
from .detection.filters import filter_mask
from .gt_cache import GroundTruth, load_ground_truth
from .submission import boxes_to_results, default_meta, write_submission

_DEFAULT_ATTR = np.array([ATTR_INDEX[DEFAULT_ATTRIBUTE[c]] for c in DETECTION_CLASSES])


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, 'detach') else np.asarray(x)


def prediction_to_global(pred: dict, ego2global) -> Dict[str, np.ndarray]:
    """One sample's ego-frame prediction dict (batch contract) -> global-frame columns."""
    boxes = _np(pred['boxes']).astype(np.float64).reshape(-1, 9)
    labels = _np(pred['labels']).astype(np.int64).reshape(-1)
    scores = _np(pred['scores']).astype(np.float64).reshape(-1)
    attrs = _np(pred.get('attrs', np.full(len(labels), -1))).astype(np.int64).reshape(-1)
    tok = pred.get('sample_token', '?')
    if not (len(boxes) == len(labels) == len(scores) == len(attrs)):
        raise ValueError(f'sample {tok}: boxes/labels/scores/attrs lengths differ '
                         f'({len(boxes)}, {len(labels)}, {len(scores)}, {len(attrs)})')
    if len(labels) and (labels.min() < 0 or labels.max() >= len(DETECTION_CLASSES)):
        raise ValueError(f'sample {tok}: labels must index DETECTION_CLASSES, got {np.unique(labels)}')
    if not (np.isfinite(boxes[:, :7]).all() and np.isfinite(scores).all()):
        raise ValueError(f'sample {tok}: non-finite box or score values in the prediction')
    g = boxes_transform(boxes, np.asarray(ego2global, dtype=np.float64))
    attrs = np.where(attrs < 0, _DEFAULT_ATTR[labels] if len(labels) else attrs, attrs)
    return dict(translation=g[:, :3], size=g[:, 3:6], yaw=g[:, 6], velocity=g[:, 7:9],
                labels=labels, scores=scores, attrs=attrs)


@METRICS.register_module()
class NuScenesDetectionMetric:
    """nuScenes detection (detection_cvpr_2019) over the samples of a split, equal to the devkit.

    Built with ``dataset=`` (uses its ``data_root``, ``version``, ``split`` and ``infos``) or an
    explicit ``data_root``/``version``/``eval_set``.  GT comes from the dataroot's tables via the
    GT cache.  A sample with more than ``max_boxes_per_sample`` boxes keeps its best-scored ones
    (with a warning) so the written submission stays valid.
    """

    def __init__(self, dataset=None, data_root: Optional[str] = None, version: Optional[str] = None,
                 eval_set: Optional[str] = None, cache_dir: Optional[str] = None,
                 protocol: Optional[dict] = None, prefix: str = 'det', allow_missing: bool = False):
        self.data_root = data_root or getattr(dataset, 'data_root', None)
        self.version = version or getattr(dataset, 'version', None)
        self.eval_set = eval_set or getattr(dataset, 'split', None)
        if not (self.data_root and self.version and self.eval_set):
            raise ValueError('NuScenesDetectionMetric needs dataset= (with data_root, version, split) '
                             'or data_root=, version= and eval_set=')
        infos = getattr(dataset, 'infos', None)
        self.expected = [i['token'] for i in infos] if infos else None
        self.cache_dir = cache_dir
        self.protocol = DetectionProtocol(**(protocol or {}))
        self.prefix = prefix
        self.allow_missing = allow_missing
        self._gt: Optional[GroundTruth] = None
        self.reset()

    def reset(self) -> None:
        self._samples: Dict[str, Dict[str, np.ndarray]] = {}

    @property
    def gt(self) -> GroundTruth:
        if self._gt is None:
            self._gt = load_ground_truth(self.data_root, self.version, self.eval_set, self.cache_dir)
        return self._gt

    def process(self, batch: dict, predictions: List[dict]) -> None:
        """Store one batch of per-sample predictions (ego frame) as global-frame arrays."""
        metas = batch['metas'] if 'metas' in batch else [batch['meta']]
        by_token = {m['sample_token']: m for m in metas}
        for i, pred in enumerate(predictions):
            tok = pred.get('sample_token') or metas[i]['sample_token']
            meta = by_token.get(tok, metas[i] if i < len(metas) else None)
            if meta is None or meta['sample_token'] != tok:
                raise KeyError(f'prediction for sample {tok} has no matching meta in the batch')
            cols = prediction_to_global(dict(pred, sample_token=tok), meta['ego2global'])
            cap = self.protocol.max_boxes_per_sample
            if len(cols['scores']) > cap:
                warnings.warn(f'sample {tok}: {len(cols["scores"])} boxes, keeping the {cap} best '
                              'scored (the protocol allows at most that many)')
                keep = np.sort(np.argsort(-cols['scores'], kind='stable')[:cap])
                cols = {k: v[keep] for k, v in cols.items()}
            self._samples[tok] = cols

    def _tokens(self) -> List[str]:
        gt = self.gt
        expected = self.expected or gt.sample_tokens
        unknown = [t for t in self._samples if t not in gt.token_index]
        if unknown:
            raise KeyError(f"sample {unknown[0]} (and {len(unknown) - 1} more) is not in split "
                           f"'{self.eval_set}' of {self.version}")
        missing = [t for t in expected if t not in self._samples]
        if missing and not self.allow_missing:
            raise ValueError(f'no predictions processed for sample {missing[0]} (and '
                             f'{len(missing) - 1} more of {len(expected)}); pass '
                             'allow_missing=True to score the processed samples only')
        return [t for t in gt.sample_tokens if t in self._samples]  # the split's order

    def predictions(self) -> DetBoxes:
        """All processed predictions as DetBoxes, samples in the split's order."""
        tokens = self._tokens()
        parts = []
        for t in tokens:
            c = self._samples[t]
            n = len(c['scores'])
            parts.append(DetBoxes(np.full(n, self.gt.token_index[t], dtype=np.int64), c['labels'],
                                  c['translation'], c['size'], c['yaw'], c['velocity'], c['attrs'],
                                  c['scores']))
        return DetBoxes.concat(parts)

    def compute(self) -> Dict[str, float]:
        gt = self.gt
        tokens = self._tokens()
        pred = self.predictions()
        pred = pred.take(filter_mask(pred, gt.ego_xyz, gt.racks, self.protocol))
        gt_boxes = gt.filtered(self.protocol)
        if len(tokens) < len(gt.sample_tokens):
            gt_boxes = gt_boxes.take(np.isin(gt_boxes.sample_idx,
                                             [gt.token_index[t] for t in tokens]))
        self.result = evaluate_detection(gt_boxes, pred, self.protocol)
        return self.result.flat(self.prefix)

    def format_results(self, path: str, meta: Optional[dict] = None) -> str:
        """Write the official submission JSON of the processed samples."""
        tokens = self._tokens()
        pred = self.predictions()
        write_submission(path, boxes_to_results(pred, self.gt.sample_tokens, tokens),
                         meta or default_meta())
        return path
