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
    return by_score[np.argsort(pred.labels[by_score], kind='stable')]


def candidate_pairs(gt: DetBoxes, pred: DetBoxes, max_dist: float
                    ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All same-sample, same-class (pred, gt) pairs with x-y center distance < max_dist."""
    n_cls = int(max(gt.labels.max(initial=0), pred.labels.max(initial=0))) + 1
    gkey = gt.sample_idx * n_cls + gt.labels
    gorder = np.argsort(gkey, kind='stable')
    gsorted = gkey[gorder]
    pkey = pred.sample_idx * n_cls + pred.labels
    start = np.searchsorted(gsorted, pkey, 'left')
    count = np.searchsorted(gsorted, pkey, 'right') - start
    out_p, out_g, out_d = [], [], []
    csum = np.cumsum(count)
    total = int(csum[-1]) if len(csum) else 0
    n_chunks = max(1, -(-total // _PAIR_CHUNK))
    cuts = np.searchsorted(csum, np.linspace(0, total, n_chunks + 1)[1:-1], 'right')
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(pred)]):
        cnt = count[lo:hi]
        p = np.repeat(np.arange(lo, hi), cnt)
        offs = np.arange(len(p)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        g = gorder[np.repeat(start[lo:hi], cnt) + offs]
        diff = pred.translation[p, :2] - gt.translation[g, :2]
        d = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])
        keep = d < max_dist
        out_p.append(p[keep]), out_g.append(g[keep]), out_d.append(d[keep])
    if not out_p:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(out_p), np.concatenate(out_g), np.concatenate(out_d)


def _greedy_rounds(rank: np.ndarray, gidx: np.ndarray, n_rank: int, n_gt: int) -> np.ndarray:
    """Resolve pairs sorted by (rank, distance, gt) -> (n_rank,) matched gt or -1."""
    match = np.full(n_rank, -1, dtype=np.int64)
    taken = np.zeros(n_gt, dtype=bool)
    big = np.iinfo(np.int64).max
    min_rank = np.full(n_gt, big, dtype=np.int64)
    while len(rank):
        first = np.ones(len(rank), dtype=bool)
        first[1:] = rank[1:] != rank[:-1]
        cand_r, cand_g = rank[first], gidx[first]      # nearest free GT of each open prediction
        np.minimum.at(min_rank, gidx, rank)            # earliest open prediction wanting each GT
        ok = min_rank[cand_g] == cand_r
        match[cand_r[ok]] = cand_g[ok]
        taken[cand_g[ok]] = True
        min_rank[gidx] = big                           # reset only the touched entries
        keep = (match[rank] < 0) & ~taken[gidx]
        rank, gidx = rank[keep], gidx[keep]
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
    # by rank, then distance; lexsort is stable and pairs come in GT order, so the first GT
    # wins a distance tie
    srt = np.lexsort((d, r))
    r, g, d = r[srt], g[srt], d[srt]
    ranks, gts = [], []
    for k, th in enumerate(thresholds):
        sel = d < th
        ranks.append(r[sel] + k * n_pred)
        gts.append(g[sel] + k * n_gt)
    # Concatenation keeps each threshold's block sorted, and blocks never share a GT id.
    flat = _greedy_rounds(np.concatenate(ranks), np.concatenate(gts), n_th * n_pred, n_th * n_gt)
    flat = flat.reshape(n_th, n_pred)                  # indexed by rank
    for k in range(n_th):
        m = flat[k]
        ok = m >= 0
        m = np.where(ok, m - k * n_gt, -1)
        match[k, order] = m
    hit = match >= 0
    rows = np.nonzero(hit)
    diff = pred.translation[rows[1], :2] - gt.translation[match[hit], :2]
    dist[hit] = np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1])
    return order, match, dist
