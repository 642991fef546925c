"""Agents of one scene: the ego, moving road users on the lane graph and static objects.

Moving agents follow grid routes (lanes for vehicles, the lane edge for bicycles, sidewalks
and crossings for pedestrians) with a speed controller that slows for turns and sometimes
stops at the stop line before a junction.  All agents of a scene are simulated together
(vectorised over agents, 10 Hz) and sampled at any timestamp afterwards.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bevstack.constants import DETECTION_CLASSES

from . import classes as C
from .paths import PathBank, route_polyline
from .town import DIRS, LANE_WIDTH, PARK_WIDTH, SIDEWALK_WIDTH, Town, random_route

SIM_DT = 0.1
ACCEL, DECEL, MAX_DECEL = 1.5, 2.0, 5.0


@dataclass
class Tracks:
    """Continuous-time tracks of A agents: class, size and (s, v) on a path, or a fixed pose."""

    cls: np.ndarray        # (A,) detection class index
    size: np.ndarray       # (A, 3) w, l, h
    moving: np.ndarray     # (A,) bool: follows a path (may stop), else parked/static
    bank: PathBank | None  # paths of the moving agents (row = index among moving agents)
    path_row: np.ndarray   # (A,) row in bank, -1 for static
    static_pose: np.ndarray  # (A, 3) x, y, yaw of static agents
    sim_t: np.ndarray      # (T,) simulation times (s from scene start)
    sim_s: np.ndarray      # (A, T) arc length along the path
    sim_v: np.ndarray      # (A, T) speed

    def __len__(self):
        return len(self.cls)

    def state_at(self, t: float):
        """Poses at time t (s): xy (A, 2), yaw (A,), speed (A,)."""
        xy = self.static_pose[:, :2].copy()
        yaw = self.static_pose[:, 2].copy()
        speed = np.zeros(len(self))
        rows = np.nonzero(self.moving)[0]
        if len(rows):
            w = np.clip((t - self.sim_t[0]) / SIM_DT, 0, len(self.sim_t) - 1.000001)
            k = int(w)
            frac = w - k
            s = self.sim_s[rows, k] * (1 - frac) + self.sim_s[rows, k + 1] * frac
            speed[rows] = self.sim_v[rows, k] * (1 - frac) + self.sim_v[rows, k + 1] * frac
            xy[rows], yaw[rows] = self.bank.lookup(self.path_row[rows], s)
        return xy, (yaw + np.pi) % (2 * np.pi) - np.pi, speed

    def boxes_at(self, t: float) -> np.ndarray:
        """(A, 7) global boxes x, y, z, w, l, h, yaw at time t."""
        xy, yaw, _ = self.state_at(t)
        z = self.size[:, 2] / 2
        return np.concatenate([xy, z[:, None], self.size, yaw[:, None]], axis=1)


def _mover(town: Town, rng, cls: int, start, direction: int, n_moves: int, s_frac: float):
    """One moving agent: its path, start arc length, cruise speed and speed constraints."""
    name = DETECTION_CLASSES[cls]
    kind = 'sidewalk' if name == 'pedestrian' else 'bike' if name == 'bicycle' else 'lane'
    nodes, dirs = random_route(town, rng, start, direction, n_moves,
                               p_straight=0.4 if kind == 'sidewalk' else 0.5)
    jitter = rng.uniform(-0.6, 0.6) if kind == 'sidewalk' else rng.uniform(-0.15, 0.15)
    xy, head, s, approach, span = route_polyline(town, nodes, dirs, kind, int(rng.integers(0, 2)),
                                                 jitter)
    first_edge = approach[0] if len(approach) else s[-1]
    s0 = s_frac * max(first_edge - 5.0, 0.0)
    lo, hi = C.CRUISE_SPEED[cls]
    cruise = rng.uniform(lo, hi)
    if name == 'pedestrian' and rng.random() < 0.25:
        cruise = 0.0  # standing pedestrian
    cons = []
    p_stop = 0.25 if kind == 'sidewalk' else 0.35
    for k in range(len(approach)):
        if rng.random() < p_stop:
            cons.append((approach[k], approach[k], 0.0, rng.uniform(1.5, 6.0)))
        if not np.isnan(span[k, 0]) and kind != 'sidewalk':
            cons.append((span[k, 0], span[k, 1], C.TURN_SPEED[cls], 0.0))
    return (xy, head, s), s0, cruise, cons, (nodes, dirs, approach)


def _follow_speed(bank: PathBank, s, half_len, half_wid, follows):
    """Speed limit (A,) from the nearest agent ahead in each follower's corridor (1 s headway).

    Mutual conflicts (crossing paths) are resolved by index: the lower index keeps going."""
    n = len(s)
    xy, head = bank.lookup(np.arange(n), s)
    fwd = np.stack([np.cos(head), np.sin(head)], axis=1)
    rel = xy[None, :, :] - xy[:, None, :]                      # (A, A, 2): j seen from i
    along = (rel * fwd[:, None, :]).sum(-1)
    lateral = np.abs(rel[..., 0] * fwd[:, None, 1] - rel[..., 1] * fwd[:, None, 0])
    gap = along - half_len[:, None] - half_len[None, :]
    blocked = (along > 0) & (lateral < half_wid[:, None] + half_wid[None, :] + 0.4) & (gap < 12.0)
    np.fill_diagonal(blocked, False)
    mutual = blocked & blocked.T
    blocked &= ~(mutual & (np.arange(n)[:, None] < np.arange(n)[None, :]))
    limit = np.where(blocked, np.maximum(gap - 2.0, 0.0) / 1.0, np.inf).min(axis=1)
    return np.where(follows, limit, np.inf)


def simulate(bank: PathBank, s0, cruise, constraints, duration: float, half_len, half_wid=None,
             follows=None):
    """Integrate the speed controller for all movers: returns times (T,), s (A, T), v (A, T).

    Agents with `follows` brake for any agent ahead in their corridor (no collision otherwise)."""
    n = len(s0)
    k_max = max([len(c) for c in constraints] + [1])
    cs = np.full((n, k_max + 1), np.inf)
    ce, cv, cw = np.full_like(cs, np.inf), np.zeros_like(cs), np.zeros_like(cs)
    for a, cons in enumerate(constraints):
        for k, (s_a, s_b, v_c, wait) in enumerate(sorted(cons)):
            margin = half_len[a] if v_c == 0 else 0.0  # stop with the front at the line
            cs[a, k], ce[a, k], cv[a, k], cw[a, k] = s_a - margin, s_b - margin, v_c, wait
    cv[:, -1] = 1e9
    s = np.asarray(s0, dtype=np.float64).copy()
    cruise = np.asarray(cruise, dtype=np.float64)
    half_len = np.asarray(half_len, dtype=np.float64)
    half_wid = None if half_wid is None else np.asarray(half_wid, dtype=np.float64)
    # skip constraints already behind the start
    k = (ce < s[:, None]).sum(axis=1)
    v = cruise.copy()
    timer = np.zeros(n)
    steps = int(np.ceil(duration / SIM_DT)) + 2
    out_s, out_v = np.empty((n, steps)), np.empty((n, steps))
    rows = np.arange(n)
    for step in range(steps):
        out_s[:, step], out_v[:, step] = s, v
        c_s, c_e, c_v, c_w = cs[rows, k], ce[rows, k], cv[rows, k], cw[rows, k]
        is_stop = c_v == 0
        dist = c_s - s
        at_stop = is_stop & (dist <= 0.3)
        timer = np.where(at_stop, timer + SIM_DT, 0.0)
        release = at_stop & (timer >= c_w)
        passed = (~is_stop & (s > c_e)) | release
        k = np.minimum(k + passed, k_max)
        timer[passed] = 0.0
        c_s, c_v = cs[rows, k], cv[rows, k]
        is_stop = c_v == 0
        dist = c_s - s
        inside = (dist <= 0) & ~is_stop
        envelope = np.sqrt(np.minimum(c_v, 1e3) ** 2 + 2 * DECEL * np.maximum(dist - 0.3, 0.0))
        target = np.minimum(cruise, np.where(inside, c_v, envelope))
        if follows is not None and n > 1:
            target = np.minimum(target, _follow_speed(bank, s, half_len, half_wid, follows))
        target = np.where(is_stop & (dist <= 0.3), 0.0, target)
        v_new = np.maximum(v + np.clip(target - v, -MAX_DECEL * SIM_DT, ACCEL * SIM_DT), 0.0)
        s_new = s + 0.5 * (v + v_new) * SIM_DT
        s = np.where(is_stop, np.minimum(s_new, np.maximum(c_s, s)), s_new)
        v = v_new
        s = np.minimum(s, bank.length)  # end of route: park there
        v = np.where(s >= bank.length, 0.0, v)
    return np.arange(steps) * SIM_DT, out_s, out_v
