"""HistoryVelocity: box velocities from the detections of the previous key frames (streaming only).

A camera BEV at ~1 m cells is too blurred for a feature correlation to see a car move
(docs/benchmarks_temporal.md), but the detector's sub-cell box centres over the 2 s of history
are sharp enough.  For each current box of a configured class the hypotheses are *standing still*
and one constant velocity per same-class box of each past frame within reach (``max_speed``, per
class ``class_max_speed``); a hypothesis' support is the number of past frames holding a same-class
box within ``support_radius`` of where the hypothesis puts the box then (for standing still a box of
any tracked class: trucks, buses and trailers swap classes between frames).  A moving hypothesis
wins only with ``MIN_EXTRA_SUPPORT`` more frames than standing still (parked rows of cars are
ambiguous); the winner is refit by least squares over its supporting centres and snapped to zero
below ``static_speed``.  Boxes with fewer than ``MIN_SUPPORT`` supporting frames keep the head's
velocity.  Past centres are moved into the current frame with the relative ego pose, so the velocity
is over the ground, in the current frame's axes (the head's convention).  Each result also gets
``track_past`` (K, num_history, 2): the supporting past centres in the current frame at the key-frame
slots ``history_seconds / num_history`` apart (oldest first), with ``track_past_mask`` (K, num_history)
(False: no supported box then, or a box the tracker does not follow), which the motion head observes
as the agent's past, and ``velocity_alternatives`` (K, alternatives, 2) with its mask: the runner-up
hypotheses (standing still included), best supported first, each refit and at least
``alternative_gap`` m/s from the chosen velocity and from each other (``TemporalGRUMotionHead``'s
prior modes extrapolate the first for a box held still: a far mover whose track was lost is often a
runner-up).  No parameters: it only changes inference outputs.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn

from ...constants import DETECTION_CLASSES
from ...registry import TRACKERS
from .bev_warp import aug_ego2global
from .temporal_encoder import frame_clock, history_window_us, meta_matrix, window_entries

__all__ = ['HistoryVelocity']

# vehicles move metres per key frame; a pedestrian moves less than a box's localisation error in 0.5 s
VEHICLE_CLASSES = ('car', 'truck', 'bus', 'trailer', 'construction_vehicle', 'motorcycle', 'bicycle')
# a physical prior, not fitted: work machines on site and cycles are slower than road traffic (the
# 15 m/s = 54 km/h default); a lower limit leaves fewer wrong hypotheses among parked neighbours
SLOW_CLASSES = {'construction_vehicle': 5.0, 'bicycle': 10.0}
MIN_SUPPORT = 2        # past frames that must hold the box for a velocity (one frame is any neighbour)
MIN_EXTRA_SUPPORT = 2  # extra frames a moving hypothesis needs over standing still (parked rows)


def _frame2global(meta: dict) -> torch.Tensor:
    """The (augmented) ego frame of a streamed frame -> global, float64 (4, 4)."""
    aug = meta_matrix(meta, 'bev_aug', 'HistoryVelocity') if meta.get('bev_aug') is not None else None
    return aug_ego2global(meta_matrix(meta, 'ego2global', 'HistoryVelocity'), aug)


def _rank(support: torch.Tensor, resid: torch.Tensor) -> torch.Tensor:
    """A hypothesis' rank: more supporting frames first, then the smaller residual (m), in float64: packed
    in float32, 2000 - 5.0 has a resolution of 1.2e-4 m, so residuals closer than that tied and the
    tie went to the lower row index, i.e. to the detector's top-k order of the frames' boxes (which
    another runtime's float noise can reorder: the streaming ONNX parity, docs/benchmarks_deploy.md)."""
    return support.double() * 1e3 - resid.double()


@TRACKERS.register_module()
class HistoryVelocity(nn.Module):
    """Per-scene cache of past detections; ``forward(det_results, metas)`` rewrites ``boxes[:, 7:9]``."""

    def __init__(self, classes: Sequence[str] = VEHICLE_CLASSES, num_history: int = 4,
                 history_seconds: float = 2.0, min_score: float = 0.1, support_radius: float = 2.5,
                 max_speed: float = 15.0, class_max_speed: Optional[Dict[str, float]] = None,
                 static_speed: float = 2.0, alternatives: int = 1, alternative_gap: float = 1.0):
        super().__init__()
        unknown = [c for c in classes if c not in DETECTION_CLASSES]
        if unknown:
            raise ValueError(f'HistoryVelocity: unknown classes {unknown}; choose from {list(DETECTION_CLASSES)}')
        if alternatives < 0 or alternative_gap <= 0:
            raise ValueError(f'HistoryVelocity: alternatives ({alternatives}) must be >= 0 and alternative_gap '
                             f'({alternative_gap} m/s) > 0')
        self.alternatives, self.alternative_gap = int(alternatives), float(alternative_gap)
        if support_radius <= 0 or max_speed <= 0 or num_history < 1 or history_seconds <= 0:
            raise ValueError(f'HistoryVelocity: support_radius ({support_radius}), max_speed ({max_speed}) and '
                             f'history_seconds ({history_seconds}) must be > 0 and num_history ({num_history}) >= 1')
        class_max_speed = dict(SLOW_CLASSES if class_max_speed is None else class_max_speed)
        unknown = [c for c in class_max_speed if c not in DETECTION_CLASSES]
        if unknown:
            raise ValueError(f'HistoryVelocity: unknown class_max_speed classes {unknown}; choose from '
                             f'{list(DETECTION_CLASSES)}')
        # (num_classes,) m/s; a plain CPU tensor (the tracker runs on CPU), not a buffer that follows .cuda()
        self.class_speed = torch.tensor([float(class_max_speed.get(c, max_speed)) for c in DETECTION_CLASSES])
        mask = torch.zeros(len(DETECTION_CLASSES), dtype=torch.bool)
        mask[[DETECTION_CLASSES.index(c) for c in classes]] = True
        self.register_buffer('class_mask', mask, persistent=False)
        self.num_history, self.window_us = int(num_history), history_window_us(history_seconds)
        self.min_score, self.radius = float(min_score), float(support_radius)
        self.static_speed = float(static_speed)
        self.step_seconds = float(history_seconds) / self.num_history  # the key-frame spacing of track_past
        self.reset_cache()

    def reset_cache(self) -> None:
        """Forget every past frame (a new scene or a new pass over the data)."""
        self._scene, self._frames = None, []  # frames: (timestamp us, frame2global, xy (M, 2), labels (M,))

    def train(self, mode: bool = True):
        self.reset_cache()
        return super().train(mode)

    @torch.no_grad()
    def forward(self, det_results: List[dict], metas: Sequence[dict]) -> List[dict]:
        """Samples in stream order; each result's ``boxes`` (K, 9) gets new (vx, vy) where supported,
        and ``track_past`` / ``track_past_mask`` (see the module doc)."""
        for res, meta in zip(det_results, metas):
            past, ts = self._history_for(meta)
            cur2global = _frame2global(meta)
            boxes, labels, scores = res['boxes'], res['labels'].long(), res['scores']
            sel = self.class_mask.to(labels.device)[labels] & (scores >= self.min_score)
            xy, lab = boxes[sel, :2].detach().double().cpu(), labels[sel].cpu()  # small: the tracker runs on CPU
            track = boxes.new_zeros(len(boxes), self.num_history, 2)          # (K, k, 2), oldest first
            track_ok = torch.zeros(len(boxes), self.num_history, dtype=torch.bool, device=boxes.device)
            alt = boxes.new_zeros(len(boxes), self.alternatives, 2)                # (K, n_alt, 2)
            alt_ok = torch.zeros(len(boxes), self.alternatives, dtype=torch.bool, device=boxes.device)
            if past and len(xy):
                vel, past_xy, past_ok, alt_sel = self._velocities(xy, lab, past, torch.linalg.inv(cur2global), ts)
                if alt_sel is not None:
                    alt[sel] = torch.nan_to_num(alt_sel).to(alt)
                    alt_ok[sel] = torch.isfinite(alt_sel).all(-1).to(alt_ok.device)
                head_vel = boxes[sel, 7:9].detach().double().cpu()
                boxes = boxes.clone()
                boxes[sel, 7:9] = torch.where(torch.isnan(vel), head_vel, vel).to(boxes)
                res['boxes'] = boxes
                slot = self._slots([ts - p[0] for p in past])                  # (F,) index into k, -1: none
                keep = slot >= 0
                track_sel = torch.zeros(len(xy), self.num_history, 2)
                ok_sel = torch.zeros(len(xy), self.num_history, dtype=torch.bool)
                track_sel[:, slot[keep]] = past_xy[:, keep].float()
                ok_sel[:, slot[keep]] = past_ok[:, keep]
                track[sel], track_ok[sel] = track_sel.to(track), ok_sel.to(track.device)
            res['track_past'], res['track_past_mask'] = track, track_ok
            if self.alternatives:
                res['velocity_alternatives'], res['velocity_alternatives_mask'] = alt, alt_ok
            self._frames.append((ts, cur2global, xy, lab))
        return det_results

    def _slots(self, ages_us: List[int]) -> torch.Tensor:
        """Past frames' ages (us) -> (F,) slot in the oldest-first ``track_past`` (-1: off the grid)."""
        steps = torch.tensor([round(a * 1e-6 / self.step_seconds) for a in ages_us], dtype=torch.long)
        return torch.where((steps >= 1) & (steps <= self.num_history), self.num_history - steps,
                           torch.full_like(steps, -1))

    def _history_for(self, meta: dict) -> tuple:
        """(past frames of this frame's scene within the window, newest first; its timestamp), by the
        encoder's rule."""
        scene, ts = frame_clock(meta, 'HistoryVelocity')
        if scene != self._scene or (self._frames and ts <= self._frames[-1][0]):
            self.reset_cache()  # a new scene, or time ran backwards: a new pass
        self._scene = scene
        self._frames = window_entries(self._frames, ts, self.window_us, self.num_history)
        return self._frames[::-1], ts

    def _velocities(self, xy: torch.Tensor, labels: torch.Tensor, past: list, global2cur: torch.Tensor,
                    ts: int) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor, Optional[torch.Tensor]]:
        """Current centres (N, 2) -> (N, 2) velocities (NaN: not enough support, keep the head's), the
        winner's supporting past centres (N, F, 2) per past frame (newest first), their mask (N, F) and
        the runner-up velocities (N, alternatives, 2) (NaN: none; None without ``alternatives``)."""
        pts, labs, dts = [], [], []
        for t, f2g, f_xy, f_lab in past:  # the <= num_history past frames, moved into the current frame
            m = global2cur @ f2g
            pts.append((f_xy @ m[:2, :2].T + m[:2, 3]).float())
            labs.append(f_lab)
            dts.append((ts - t) * 1e-6)
        xy, n = xy.float(), len(xy)
        dt = torch.tensor(dts)                                              # (F,)
        q, q_lab = torch.cat(pts), torch.cat(labs)                         # (M, 2), (M,)
        q_dt = torch.cat([dt[i].expand(len(p)) for i, p in enumerate(pts)])  # (M,)
        # hypotheses (P): standing still for every box, then one constant velocity per reachable
        # same-class past box (sparse: most pairs are out of reach)
        reach = (labels[:, None] == q_lab[None]) & (
            torch.cdist(xy, q) <= self.class_speed[q_lab] * q_dt[None])  # (N, M): speed <= the limit
        own, src = reach.nonzero(as_tuple=True)
        owner = torch.cat([torch.arange(n), own])                          # (P,)
        hyp_v = torch.cat([xy.new_zeros(n, 2), (xy[own] - q[src]) / q_dt[src, None]])  # (P, 2)
        any_class = torch.arange(len(owner)) < n  # (P,): standing still is supported by any tracked class
        support, resid, match_xy, match_ok = self._support(xy[owner], labels[owner], hyp_v, pts, labs, dt, any_class)
        # per box: the best moving hypothesis (most frames, then tightest) against standing still
        rank = _rank(support, resid)
        key = torch.where(torch.arange(len(owner)) < n, torch.full_like(rank, -1e9), rank)
        best_key = torch.full((n,), -1e9, dtype=key.dtype).scatter_reduce(0, owner, key, 'amax')
        is_best = (key == best_key[owner]) & (key > -1e9)
        best = torch.arange(n).scatter_reduce(0, owner[is_best], torch.nonzero(is_best)[:, 0], 'amin',
                                              include_self=False)          # (N,) index into P (self: none)
        moving = (best >= n) & (support[best] >= support[:n] + MIN_EXTRA_SUPPORT)
        best = torch.where(moving, best, torch.arange(n))
        vel = self._fit(xy, match_xy[best], match_ok[best], dt)
        enough = support[best] >= MIN_SUPPORT
        vel = torch.where(enough[:, None], vel, torch.full_like(vel, float('nan'))).double()
        alt = self._alternatives(owner, support, resid, match_xy, match_ok, xy, dt, vel) if self.alternatives else None
        return vel, match_xy[best], match_ok[best] & enough[:, None], alt

    def _alternatives(self, owner, support, resid, match_xy, match_ok, xy, dt, chosen) -> torch.Tensor:
        """Per box the next best supported hypotheses (P owners) after ``chosen`` (N, 2), refit, each
        ``alternative_gap`` apart from the ones before -> (N, alternatives, 2), NaN where none is left."""
        n, p_n = len(xy), len(owner)
        v_all = self._fit(xy[owner], match_xy, match_ok, dt)                         # (P, 2)
        key, idx = _rank(support, resid), torch.arange(p_n)
        cand = support >= MIN_SUPPORT                                          # (P,)
        taken, out = chosen.float(), []
        for _ in range(self.alternatives):  # a few ranks, vectorised over the boxes
            cand = cand & ~((v_all - taken[owner]).norm(dim=-1) < self.alternative_gap)  # NaN taken: no veto
            k = torch.where(cand, key, torch.full_like(key, -float('inf')))
            top = torch.full((n,), -float('inf'), dtype=k.dtype).scatter_reduce(0, owner, k, 'amax')
            hit = cand & (k == top[owner])
            pick = torch.full((n,), p_n).scatter_reduce(0, owner[hit], idx[hit], 'amin')  # (N,), p_n: none
            taken = torch.where((pick < p_n)[:, None], v_all[pick.clamp(max=p_n - 1)], torch.full_like(taken, float('nan')))
            out.append(taken)
        return torch.stack(out, 1).double()                                          # (N, alternatives, 2)

    def _fit(self, xy: torch.Tensor, past_xy: torch.Tensor, past_ok: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
        """``_refit``, snapped to zero below ``static_speed``: (N, 2) m/s."""
        vel = self._refit(xy, past_xy, past_ok, dt)
        return torch.where(vel.norm(dim=-1, keepdim=True) < self.static_speed, torch.zeros_like(vel), vel)

    def _support(self, xy, labels, hyp_v, pts, labs, dt, any_class):
        """Per hypothesis (P): supporting frames, residual, matched centres (P, F, 2) and their mask."""
        p_n = len(hyp_v)
        support, resid = torch.zeros(p_n), torch.zeros(p_n)
        match_xy, match_ok = torch.zeros(p_n, len(pts), 2), torch.zeros(p_n, len(pts), dtype=torch.bool)
        for f, (p, lab) in enumerate(zip(pts, labs)):  # over the <= num_history frames
            if not len(p):
                continue
            d = torch.cdist(xy - hyp_v * dt[f], p)                          # (P, M_f)
            d = torch.where((labels[:, None] == lab[None]) | any_class[:, None], d, torch.full_like(d, float('inf')))
            dmin, j = d.min(-1)                                             # (P,)
            ok = dmin <= self.radius
            support += ok
            resid += torch.where(ok, dmin, torch.full_like(dmin, self.radius))
            match_xy[:, f], match_ok[:, f] = p[j], ok
        return support, resid, match_xy, match_ok

    @staticmethod
    def _refit(xy: torch.Tensor, past_xy: torch.Tensor, past_ok: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
        """Least-squares slope through the current centre (N, 2) and the supporting past ones
        (N, F, 2) with mask (N, F) at times -dt (F,) -> (N, 2) m/s."""
        t = torch.cat([torch.zeros(1), -dt])[None].expand(len(xy), -1)               # (N, 1 + F)
        x = torch.cat([xy[:, None], past_xy], 1)                                      # (N, 1 + F, 2)
        w = torch.cat([torch.ones_like(past_ok[:, :1]), past_ok], 1).float()          # (N, 1 + F)
        t_mean = (w * t).sum(1, keepdim=True) / w.sum(1, keepdim=True)
        x_mean = (w[..., None] * x).sum(1, keepdim=True) / w.sum(1, keepdim=True)[..., None]
        tc = (t - t_mean) * w
        denom = (tc * (t - t_mean)).sum(1).clamp_min(1e-9)                             # (N,)
        return (tc[..., None] * (x - x_mean)).sum(1) / denom[:, None]
