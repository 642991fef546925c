"""Motion forecasting metrics: per-agent minADE_K / minFDE_K / miss, and ``MotionMetric``.

Per-agent functions take batched ``trajs (N, M, T, 2)``, ``gt (N, T, 2)``, ``probs (N, M)`` and
an optional ``mask (N, T)`` of valid future steps.  Modes are ranked as the devkit ranks them
(``np.flip(probs.argsort())``: tied probabilities put the later mode first) and the best of the
top ``k`` (clamped to M) counts.  Without a mask they equal ``min_ade_k``, ``min_fde_k`` and
``miss_rate_top_k`` of nuscenes.eval.prediction.metrics (column k-1).

``MotionMetric`` follows UniAD's motion evaluation (its eval_utils/nuscenes_eval_motion.py):

* class groups: ``car`` = car, truck, bus, trailer, construction_vehicle, motorcycle, bicycle;
  ``pedestrian`` = pedestrian (UniAD's category_to_motion_name);
* predicted agents (score >= ``score_thresh``) are matched to GT agents of the same group and
  sample greedily by descending score, center distance strictly < 2 m (the detection rule);
* errors use absolute future positions in the ego frame (box center + offsets), only over the
  GT's valid future steps; agents without a valid future step are skipped;
* minFDE is taken at the last valid step; a miss (MR) is, as UniAD's ``miss_rate``, the best
  mode's **maximum** error over valid steps being **> 2 m** (the devkit uses >= : set
  ``miss_inclusive=True``);
* EPA = (matched agents whose minFDE < 2 m  -  0.5 * unmatched predictions) / GT agents;
* ``minADE_zero_motion`` / ``minFDE_zero_motion``: the same matched agents predicted to stand
  still at their detected centers (what forecasting adds over no forecast);
* ``off_road_rate``: over the same matched agents, the mean share of modes that leave the
  drivable area (the devkit's OffRoadRate, see off_road.py), when the samples' ``meta`` give
  ``location`` and ``ego2global`` and a map root is known (``map_root=`` or the dataset's).

The reported ``motion/minADE`` etc. are the car group (as UniAD's tables); each group also has
``motion/<group>/...`` keys.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from bevstack.constants import DETECTION_CLASSES
from bevstack.registry import METRICS

from .detection.boxes import DetBoxes
from .detection.matching import greedy_match
from .off_road import OffRoad

MOTION_GROUPS = {
    'car': ('car', 'truck', 'bus', 'trailer', 'construction_vehicle', 'motorcycle', 'bicycle'),
    'pedestrian': ('pedestrian',),
}


def _topk_modes(probs: np.ndarray, k: int) -> np.ndarray:
    """(N, min(k, M)) mode indices, most probable first (the devkit's ranking)."""
    order = np.flip(np.argsort(probs, axis=-1), axis=-1)
    return order[:, :max(1, min(k, probs.shape[1]))]


def _dist(trajs, gt) -> np.ndarray:
    return np.linalg.norm(trajs - gt[:, None], axis=-1)             # (N, M, T)


def _full_mask(gt, mask):
    return np.ones(gt.shape[:2], bool) if mask is None else np.asarray(mask, bool)


def _pick(per_mode: np.ndarray, probs: np.ndarray, k: int) -> np.ndarray:
    top = _topk_modes(probs, k)
    return np.take_along_axis(per_mode, top, axis=1)                 # (N, k)


def min_ade_k(trajs, gt, probs, k: int, mask=None) -> np.ndarray:
    """(N,) mean error over valid steps of the best of the top-k modes (NaN: no valid step)."""
    m = _full_mask(gt, mask)
    d = _dist(trajs, gt)
    cnt = m.sum(1)
    with np.errstate(invalid='ignore', divide='ignore'):
        ade = (d * m[:, None]).sum(-1) / cnt[:, None]
    return _pick(ade, probs, k).min(1)


def _last_valid(m: np.ndarray) -> np.ndarray:
    return m.shape[1] - 1 - np.argmax(m[:, ::-1], axis=1)


def min_fde_k(trajs, gt, probs, k: int, mask=None) -> np.ndarray:
    """(N,) error at the last valid step of the best of the top-k modes (NaN: no valid step)."""
    m = _full_mask(gt, mask)
    d = _dist(trajs, gt)
    last = _last_valid(m)
    fde = np.take_along_axis(d, last[:, None, None].repeat(d.shape[1], 1), axis=2)[..., 0]
    fde = np.where(m.any(1)[:, None], fde, np.nan)
    return _pick(fde, probs, k).min(1)


def miss_top_k(trajs, gt, probs, k: int, tolerance: float = 2.0, mask=None,
               inclusive: bool = True, use_max: bool = True) -> np.ndarray:
    """(N,) True when every top-k mode misses: its max (or final) valid-step error >= tolerance
    (``inclusive``, the devkit's rule) or > tolerance (UniAD's rule)."""
    m = _full_mask(gt, mask)
    d = _dist(trajs, gt)
    if use_max:
        err = np.where(m[:, None], d, -np.inf).max(-1)
    else:
        last = _last_valid(m)
        err = np.take_along_axis(d, last[:, None, None].repeat(d.shape[1], 1), axis=2)[..., 0]
    miss = err >= tolerance if inclusive else err > tolerance
    return _pick(miss, probs, k).all(1)


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, 'detach') else np.asarray(x)


@METRICS.register_module()
class MotionMetric:
    """minADE_K / minFDE_K / MR / EPA over predicted agents matched to GT (module docstring)."""

    def __init__(self, dataset=None, k: int = 6, match_dist: float = 2.0, miss_dist: float = 2.0,
                 score_thresh: float = 0.0, miss_inclusive: bool = False,
                 groups: Optional[Dict[str, Sequence[str]]] = None, prefix: str = 'motion',
                 map_root: Optional[str] = None, off_road: bool = True):
        self.k, self.match_dist, self.miss_dist = k, match_dist, miss_dist
        root = (map_root or getattr(dataset, 'data_root', None)) if off_road else None
        self.off_road = OffRoad(root) if root else None
        self.score_thresh, self.miss_inclusive, self.prefix = score_thresh, miss_inclusive, prefix
        self.groups = dict(groups or MOTION_GROUPS)
        self.group_of = np.full(len(DETECTION_CLASSES), -1, dtype=np.int64)
        for gi, names in enumerate(self.groups.values()):
            self.group_of[[DETECTION_CLASSES.index(n) for n in names]] = gi
        self.reset()

    def reset(self) -> None:
        self._gt, self._pred, self._meta = [], [], []

    def add(self, gt: dict, pred: dict, meta: Optional[dict] = None) -> None:
        """One sample. gt: boxes (M, 9), labels, traj (M, T, 2), traj_mask (M, T);
        pred: boxes (K, 9), labels, scores, trajs (K, n_modes, T, 2), traj_scores (K, n_modes);
        meta (for the off-road rate): location, ego2global (4, 4)."""
        ok = meta is not None and 'location' in meta and 'ego2global' in meta
        self._meta.append((str(meta['location']), np.asarray(meta['ego2global'], np.float64))
                          if ok else None)
        s = len(self._gt)
        g_lab = self.group_of[_np(gt['labels']).astype(np.int64)]
        keep = g_lab >= 0
        self._gt.append(dict(sample=np.full(keep.sum(), s), group=g_lab[keep],
                             xy=_np(gt['boxes'])[keep, :2].astype(np.float64),
                             traj=_np(gt['traj'])[keep].astype(np.float64),
                             mask=_np(gt['traj_mask'])[keep].astype(bool)))
        p_lab = self.group_of[_np(pred['labels']).astype(np.int64)]
        scores = _np(pred['scores']).astype(np.float64)
        keep = (p_lab >= 0) & (scores >= self.score_thresh)
        self._pred.append(dict(sample=np.full(keep.sum(), s), group=p_lab[keep], score=scores[keep],
                               xy=_np(pred['boxes'])[keep, :2].astype(np.float64),
                               z=_np(pred['boxes'])[keep, 2].astype(np.float64),
                               trajs=_np(pred['trajs'])[keep].astype(np.float64),
                               probs=_np(pred['traj_scores'])[keep].astype(np.float64)))

    def process(self, batch: dict, predictions) -> None:
        metas = batch.get('metas') or [batch.get('meta')] * len(predictions)
        for i, pred in enumerate(predictions):
            self.add(dict(boxes=batch['gt_boxes'][i], labels=batch['gt_labels'][i],
                          traj=batch['gt_traj'][i], traj_mask=batch['gt_traj_mask'][i]), pred,
                     metas[i] if i < len(metas) else None)

    def _off_road(self, p: dict, rows: np.ndarray, pr_abs: np.ndarray) -> Optional[np.ndarray]:
        """(len(rows),) share of each agent's modes off road; None without maps or metas."""
        if self.off_road is None or any(m is None for m in self._meta):
            return None
        samples = p['sample'][rows].astype(np.int64)
        e2g = np.stack([m[1] for m in self._meta])[samples]                      # (A, 4, 4)
        pts = np.concatenate([pr_abs, np.broadcast_to(p['z'][rows][:, None, None, None],
                                                      pr_abs.shape[:3] + (1,))], axis=-1)
        glob = np.einsum('aij,amtj->amti', e2g[:, :2, :3], pts) + e2g[:, None, None, :2, 3]
        locs = np.array([m[0] for m in self._meta])[samples]
        if not self.off_road.available(locs):
            return None
        share = np.zeros(len(rows))
        for loc in np.unique(locs):  # one mask per map location
            at = np.flatnonzero(locs == loc)
            share[at] = self.off_road.modes_off_road(glob[at], loc).mean(1)
        return share

    @staticmethod
    def _cat(rows, key):
        return np.concatenate([r[key] for r in rows]) if rows else np.zeros(0)

    def compute(self) -> Dict[str, float]:
        if not self._gt:
            raise RuntimeError('MotionMetric.compute() before any process() call')
        g = {k: self._cat(self._gt, k) for k in ('sample', 'group', 'xy', 'traj', 'mask')}
        p = {k: self._cat(self._pred, k) for k in ('sample', 'group', 'score', 'xy', 'z', 'trajs', 'probs')}
        n_g, n_p = len(g['group']), len(p['group'])

        def boxes(d, scores=None):
            n = len(d['group'])
            xyz = np.c_[d['xy'].reshape(n, 2), np.zeros(n)]
            return DetBoxes(d['sample'].astype(np.int64), d['group'].astype(np.int64), xyz,
                            np.ones((n, 3)), np.zeros(n), np.zeros((n, 2)), np.full(n, -1), scores)
        _, match, _ = greedy_match(boxes(g), boxes(p, p['score']), (self.match_dist,))
        match = match[0]
        hit = np.flatnonzero(match >= 0)
        gi = match[hit]
        mask = g['mask'][gi] if n_g else np.zeros((0, 0), bool)
        valid = mask.any(1) if len(hit) else np.zeros(0, bool)
        gt_abs = g['traj'][gi] + g['xy'][gi][:, None] if len(hit) else np.zeros((0, 1, 2))
        pr_abs = p['trajs'][hit] + p['xy'][hit][:, None, None] if len(hit) else np.zeros((0, 1, 1, 2))
        probs = p['probs'][hit] if len(hit) else np.zeros((0, 1))
        off_road = self._off_road(p, hit, pr_abs) if len(hit) else None
        out = {}
        for gidx, gname in enumerate(self.groups):
            sel = (p['group'][hit] == gidx) & valid if len(hit) else np.zeros(0, bool)
            n_gt = int((g['group'] == gidx).sum()) if n_g else 0
            n_fp = int(((p['group'] == gidx) & (match < 0)).sum()) if n_p else 0
            a = (pr_abs[sel], gt_abs[sel], probs[sel])
            ade = min_ade_k(*a, self.k, mask[sel]) if sel.any() else np.zeros(0)
            fde = min_fde_k(*a, self.k, mask[sel]) if sel.any() else np.zeros(0)
            miss = miss_top_k(*a, self.k, self.miss_dist, mask[sel], inclusive=self.miss_inclusive) \
                if sel.any() else np.zeros(0, bool)
            # zero motion: each matched prediction stays at its own detected center
            still = np.broadcast_to(p['xy'][hit][sel][:, None, None], (sel.sum(), 1) + gt_abs.shape[1:])
            zero_ade = min_ade_k(still, gt_abs[sel], np.ones((sel.sum(), 1)), 1, mask[sel]) \
                if sel.any() else np.zeros(0)
            zero_fde = min_fde_k(still, gt_abs[sel], np.ones((sel.sum(), 1)), 1, mask[sel]) \
                if sel.any() else np.zeros(0)
            n_traj_tp = int((fde < self.miss_dist).sum())
            mean = (lambda x: float(np.mean(x)) if len(x) else float('nan'))
            vals = {'minADE': mean(ade), 'minFDE': mean(fde), 'MR': mean(miss.astype(float)),
                    'EPA': (n_traj_tp - 0.5 * n_fp) / n_gt if n_gt else float('nan'),
                    'minADE_zero_motion': mean(zero_ade), 'minFDE_zero_motion': mean(zero_fde),
                    'num_matched': float(sel.sum()), 'num_gt': float(n_gt)}
            if off_road is not None:
                vals['off_road_rate'] = mean(off_road[sel])
            out.update({f'{self.prefix}/{gname}/{k}': v for k, v in vals.items()})
            if gidx == 0:
                out.update({f'{self.prefix}/{k}': v for k, v in vals.items()
                            if not k.startswith('num_')})
        return out
