"""The detection metric core: filtered GT + predictions (arrays) -> mAP, NDS, TP errors."""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np

from .accumulate import ClassCurve, calc_ap, calc_tp, class_curve, tp_errors
from .boxes import DetBoxes
from .matching import greedy_match
from .protocol import (ORIENTATION_PERIOD_PI, TP_METRICS, TP_SHORT, UNDEFINED_TP,
                       DetectionProtocol)


@dataclass
class DetectionResult:
    """Per-class APs and TP errors plus the devkit's summary numbers derived from them."""

    protocol: DetectionProtocol
    label_aps: Dict[str, Dict[float, float]]
    label_tp_errors: Dict[str, Dict[str, float]]
    curves: Dict[Tuple[str, float], ClassCurve] = field(default_factory=dict)
    eval_time: Optional[float] = None

    @property
    def mean_dist_aps(self) -> Dict[str, float]:
        return {c: float(np.mean(list(d.values()))) for c, d in self.label_aps.items()}

    @property
    def mean_ap(self) -> float:
        return float(np.mean(list(self.mean_dist_aps.values())))

    @property
    def tp_errors(self) -> Dict[str, float]:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)  # all-NaN column -> NaN
            return {m: float(np.nanmean([self.label_tp_errors[c][m]
                                         for c in self.protocol.class_names]))
                    for m in TP_METRICS}

    @property
    def tp_scores(self) -> Dict[str, float]:
        # Python's max(0.0, nan) is 0.0, as in the devkit's DetectionMetrics.tp_scores.
        return {m: max(0.0, 1.0 - e) for m, e in self.tp_errors.items()}

    @property
    def nd_score(self) -> float:
        total = float(self.protocol.mean_ap_weight * self.mean_ap + np.sum(list(self.tp_scores.values())))
        return total / float(self.protocol.mean_ap_weight + len(self.tp_scores))

    def summary(self, meta: Optional[dict] = None) -> dict:
        """The devkit's metrics_summary.json content."""
        out = {'label_aps': self.label_aps, 'mean_dist_aps': self.mean_dist_aps,
               'mean_ap': self.mean_ap, 'label_tp_errors': self.label_tp_errors,
               'tp_errors': self.tp_errors, 'tp_scores': self.tp_scores,
               'nd_score': self.nd_score, 'eval_time': self.eval_time,
               'cfg': self.protocol.serialize()}
        if meta is not None:
            out['meta'] = dict(meta)
        return out

    def details(self) -> dict:
        """The devkit's metrics_details.json content (needs ``curves``)."""
        return {f'{c}:{th}': cur.serialize() for (c, th), cur in self.curves.items()}

    def flat(self, prefix: str = 'det') -> Dict[str, float]:
        """Flat metric keys: det/mAP, det/NDS, det/mATE..., det/AP/<cls>, det/ATE/<cls>..."""
        out = {f'{prefix}/mAP': self.mean_ap, f'{prefix}/NDS': self.nd_score}
        out.update({f'{prefix}/m{TP_SHORT[m]}': v for m, v in self.tp_errors.items()})
        for c, ap in self.mean_dist_aps.items():
            out[f'{prefix}/AP/{c}'] = ap
            for th, v in self.label_aps[c].items():
                out[f'{prefix}/AP@{th}/{c}'] = v
            for m in TP_METRICS:
                out[f'{prefix}/{TP_SHORT[m]}/{c}'] = self.label_tp_errors[c][m]
        return out


def _all_tp_errors(gt: DetBoxes, pred: DetBoxes, names, order: np.ndarray, match_k: np.ndarray,
                   dist_k: np.ndarray) -> Tuple[Dict[str, np.ndarray], np.ndarray]:
    """TP errors of every class at one threshold in one vectorised pass -> (errors of the TPs in
    processing order, (n_cls + 1,) bounds of each class's TPs in them)."""
    m = match_k[order]
    tp_pred = order[m >= 0]
    pi_cls = np.array([c in ORIENTATION_PERIOD_PI for c in names])
    labels = pred.labels[tp_pred]
    period = np.where(pi_cls[labels], np.pi, 2 * np.pi)
    errors = tp_errors(gt, pred, match_k[tp_pred], tp_pred, dist_k[tp_pred], period)
    return errors, np.searchsorted(labels, np.arange(len(names) + 1))  # order is grouped by class


def evaluate_detection(gt: DetBoxes, pred: DetBoxes, protocol: DetectionProtocol = None,
                       keep_curves: bool = False) -> DetectionResult:
    """Score already-filtered global-frame GT and predictions with the nuScenes protocol."""
    protocol = protocol or DetectionProtocol()
    t0 = time.time()
    ths = tuple(protocol.dist_ths)
    order, match, dist = greedy_match(gt, pred, ths)
    k_tp = ths.index(protocol.dist_th_tp)
    names = protocol.class_names
    npos = np.bincount(gt.labels, minlength=len(names))
    sorted_labels = pred.labels[order]
    bounds = np.searchsorted(sorted_labels, np.arange(len(names) + 1))
    all_errors = {k: _all_tp_errors(gt, pred, names, order, match[k], dist[k])
                  for k in range(len(ths)) if k == k_tp or keep_curves}
    label_aps, label_tp = {}, {}
    curves = {}
    for ci, cname in enumerate(names):
        seg = order[bounds[ci]:bounds[ci + 1]]     # this class's predictions, processing order
        scores = pred.scores[seg]
        label_aps[cname] = {}
        for k, th in enumerate(ths):
            is_tp = match[k, seg] >= 0
            errors = None
            if k in all_errors:
                err, tb = all_errors[k]
                errors = {name: v[tb[ci]:tb[ci + 1]] for name, v in err.items()}
            curve = class_curve(is_tp, scores, int(npos[ci]), errors)
            label_aps[cname][th] = calc_ap(curve, protocol.min_recall, protocol.min_precision)
            if keep_curves:
                curves[(cname, th)] = curve
            if k == k_tp:
                tp_curve = curve
        label_tp[cname] = {
            m: (np.nan if m in UNDEFINED_TP.get(cname, ()) else calc_tp(tp_curve, protocol.min_recall, m))
            for m in TP_METRICS}
    return DetectionResult(protocol, label_aps, label_tp, curves, eval_time=time.time() - t0)
