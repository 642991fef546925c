"""Greedy center-distance matching of the nuScenes protocol, vectorised over all samples,
classes and thresholds at once.

The devkit (``accumulate`` in nuscenes/eval/detection/algo.py) walks the predictions of a class
by descending score (equal scores: later box first) and gives each the nearest still-free GT of
its sample and class, if strictly closer than the threshold (first GT wins a distance tie).
Here the same result comes from rounds over sparse (pred, GT) candidate pairs: a prediction
commits to its nearest free candidate once no earlier unresolved prediction still has that GT
among its candidates -- then nothing that runs before it in the devkit's order can take it.
"""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np

from .boxes import DetBoxes

_PAIR_CHUNK = 4_000_000  # candidate pairs generated per chunk (bounds memory)


def prediction_order(pred: DetBoxes) -> np.ndarray:
    """Indices of predictions grouped by class, then by descending score, ties later-box-first."""
    rev = np.arange(len(pred))[::-1]
    by_score = rev[np.argsort(-pred.scores[::-1], kind='stable')]  # ties: later box first
    labels = pred.labels[by_score]
    if len(labels) and 0 <= labels.min() and labels.max() < 256:
        labels = labels.astype(np.uint8)  # same stable order; numpy radix-sorts 8-bit keys
    return by_score[np.argsort(labels, kind='stable')]


def candidate_pairs(gt: DetBoxes, pred: DetBoxes, max_dist: float
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Same-sample, same-class (pred, gt) pairs with x-y center distance < max_dist.

    Boxes are binned in max_dist-sized cells; a pair can only join neighbouring cells.  The
    result is grouped by prediction (ascending).
    """
    empty = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    if len(gt) == 0 or len(pred) == 0:
        return empty
    n_cls = int(max(gt.labels.max(), pred.labels.max())) + 1
    gcell = np.floor(gt.translation[:, :2] / max_dist).astype(np.int64)
    pcell = np.floor(pred.translation[:, :2] / max_dist).astype(np.int64)
    lo = np.minimum(gcell.min(0), pcell.min(0)) - 1
    gcell, pcell = gcell - lo, pcell - lo                 # >= 1, so cell - 1 stays >= 0
    width = int(max(gcell.max(), pcell.max())) + 2
    gkey = ((gt.sample_idx * n_cls + gt.labels) * width + gcell[:, 0]) * width + gcell[:, 1]
    gorder = np.argsort(gkey, kind='stable')
    gsorted = gkey[gorder]
    pbase = ((pred.sample_idx * n_cls + pred.labels) * width + pcell[:, 0]) * width + pcell[:, 1]
    out_p, out_g, out_d = [], [], []
    for dx in (-1, 0, 1):                                 # the 3 cells dy = -1..1 are adjacent keys
        first = pbase + dx * width - 1
        start = np.searchsorted(gsorted, first, 'left')
        count = np.searchsorted(gsorted, first + 2, 'right') - start
        csum = np.cumsum(count)
        total = int(csum[-1])
        n_chunks = max(1, -(-total // _PAIR_CHUNK))
        cuts = np.searchsorted(csum, np.linspace(0, total, n_chunks + 1)[1:-1], 'right')
        for lo_p, hi_p in zip(np.r_[0, cuts], np.r_[cuts, len(pred)]):
            cnt = count[lo_p:hi_p]
            p = np.repeat(np.arange(lo_p, hi_p), cnt)
            offs = np.arange(len(p)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            g = gorder[np.repeat(start[lo_p:hi_p], cnt) + offs]
            diff = pred.translation[p, :2] - gt.translation[g, :2]
            d = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])
            keep = d < max_dist
            out_p.append(p[keep]), out_g.append(g[keep]), out_d.append(d[keep])
    p, g, d = np.concatenate(out_p), np.concatenate(out_g), np.concatenate(out_d)
    srt = np.argsort(p, kind='stable')                    # merges the three sorted runs
    return p[srt], g[srt], d[srt]


def _greedy_rounds(pidx: np.ndarray, gidx: np.ndarray, dist: np.ndarray, rank: np.ndarray,
                   n_pred: int, n_gt: int) -> np.ndarray:
    """Resolve pairs grouped by prediction -> (n_pred,) matched gt or -1.

    Each round, every open prediction picks its nearest free GT (lowest GT index on a distance
    tie) and keeps it if no earlier-ranked open prediction still has that GT as a candidate.
    """
    match = np.full(n_pred, -1, dtype=np.int64)
    taken = np.zeros(n_gt, dtype=bool)
    big = np.iinfo(np.int64).max
    min_rank = np.full(n_gt, big, dtype=np.int64)
    while len(pidx):
        head = np.flatnonzero(np.r_[True, pidx[1:] != pidx[:-1]])
        seg_len = np.diff(np.r_[head, len(pidx)])
        dmin = np.minimum.reduceat(dist, head)
        at_min = dist == np.repeat(dmin, seg_len)
        cand_g = np.minimum.reduceat(np.where(at_min, gidx, big), head)
        cand_p = pidx[head]
        np.minimum.at(min_rank, gidx, rank)            # earliest open prediction wanting each GT
        ok = min_rank[cand_g] == rank[head]
        match[cand_p[ok]] = cand_g[ok]
        taken[cand_g[ok]] = True
        min_rank[gidx] = big                           # reset only the touched entries
        keep = (match[pidx] < 0) & ~taken[gidx]
        pidx, gidx, dist, rank = pidx[keep], gidx[keep], dist[keep], rank[keep]
    return match


def greedy_match(gt: DetBoxes, pred: DetBoxes, thresholds: Sequence[float]
                 ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match predictions to GT at every threshold.

    Returns ``order`` (the devkit's processing order of predictions), ``match`` (n_th, N_pred)
    with the matched GT index or -1 per prediction (indexed like ``pred``), and ``dist``
    (n_th, N_pred) with the center distance of the match (NaN where unmatched).
    """
    n_th, n_pred, n_gt = len(thresholds), len(pred), len(gt)
    order = prediction_order(pred)
    match = np.full((n_th, n_pred), -1, dtype=np.int64)
    dist = np.full((n_th, n_pred), np.nan)
    if n_pred == 0 or n_gt == 0:
        return order, match, dist
    p, g, d = candidate_pairs(gt, pred, max(thresholds))
    rank_of = np.empty(n_pred, dtype=np.int64)
    rank_of[order] = np.arange(n_pred)
    r = rank_of[p]
    blocks = [(d < th) for th in thresholds]
    # One problem for all thresholds: block k uses prediction ids + k*n_pred, GT ids + k*n_gt.
    flat = _greedy_rounds(np.concatenate([p[b] + k * n_pred for k, b in enumerate(blocks)]),
                          np.concatenate([g[b] + k * n_gt for k, b in enumerate(blocks)]),
                          np.concatenate([d[b] for b in blocks]),
                          np.concatenate([r[b] for b in blocks]), n_th * n_pred, n_th * n_gt)
    flat = flat.reshape(n_th, n_pred)
    match[:] = np.where(flat >= 0, flat - np.arange(n_th)[:, None] * n_gt, -1)
    hit = match >= 0
    rows = np.nonzero(hit)
    diff = pred.translation[rows[1], :2] - gt.translation[match[hit], :2]
    dist[hit] = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])
    return order, match, dist
