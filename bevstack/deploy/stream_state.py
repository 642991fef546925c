"""The state a runtime carries between frames of the streaming graph, by the eager encoder's rules.

The window of previous frames follows ``TemporalBEVEncoder.stream_history``: the newest
``num_history`` frames of the current scene no older than ``history_window_us(history_seconds)``,
oldest first, missing slots zeros with ``hist_valid`` False and an identity pose; a new scene, or time
running backwards, starts from zeros. ``prev2cur`` is ``bev_warp.relative_pose`` in float64 on the host.
"""
from __future__ import annotations

from typing import Dict, Sequence

import numpy as np
import torch

from ..models.temporal.bev_warp import relative_pose
from ..models.temporal.temporal_encoder import frame_clock, history_window_us, meta_matrix, window_entries

__all__ = ['StreamState']


def _aug(meta: dict) -> torch.Tensor:
    return meta_matrix(meta, 'bev_aug', 'StreamState') if meta.get('bev_aug') is not None else torch.eye(4, dtype=torch.float64)


class StreamState:
    """``inputs(meta)``: the graph's state inputs for a frame (batch of 1); ``push(meta, frames)``: that
    frame's state outputs (``state`` of export.json: output name -> the input it feeds)."""

    def __init__(self, num_history: int, history_seconds: float, frame_shapes: Dict[str, Sequence[int]]):
        self.k, self.window_us = int(num_history), history_window_us(history_seconds)
        self.frame_shapes = {name: tuple(int(v) for v in shape) for name, shape in frame_shapes.items()}
        self.reset()

    def reset(self) -> None:
        self._scene, self._entries = None, []  # entries: (timestamp, ego2global, bev_aug, frames), oldest first

    def inputs(self, meta: dict) -> Dict[str, np.ndarray]:
        """hist_* (1, k, ...) float32, prev2cur (1, k, 4, 4) float64, hist_valid (1, k) bool."""
        scene, ts = frame_clock(meta, 'StreamState')
        if scene != self._scene or (self._entries and ts <= self._entries[-1][0]):
            self.reset()  # a new scene, or a new pass over it
        self._scene = scene
        self._entries = window_entries(self._entries, ts, self.window_us, self.k)
        first = self.k - len(self._entries)
        out = {name: np.zeros((1, self.k, *shape), np.float32) for name, shape in self.frame_shapes.items()}
        poses = torch.eye(4, dtype=torch.float64).repeat(1, self.k, 1, 1)
        augs = poses.clone()
        valid = np.zeros((1, self.k), bool)
        for slot, (_, pose, aug, frames) in enumerate(self._entries, first):
            poses[0, slot], augs[0, slot], valid[0, slot] = pose, aug, True
            for name, frame in frames.items():
                out[name][0, slot] = frame
        cur, cur_aug = meta_matrix(meta, 'ego2global', 'StreamState'), _aug(meta)
        out['prev2cur'] = relative_pose(poses, cur.expand(1, self.k, 4, 4), augs,
                                        cur_aug.expand(1, self.k, 4, 4)).numpy()
        out['hist_valid'] = valid
        return out

    def push(self, meta: dict, frames: Dict[str, np.ndarray]) -> None:
        """Keep this frame's state (input name -> (C, H, W)) for the next frames of its scene."""
        unknown = sorted(set(frames) - set(self.frame_shapes))
        if unknown:
            raise KeyError(f'StreamState: unknown state {unknown}; it carries {sorted(self.frame_shapes)}')
        _, ts = frame_clock(meta, 'StreamState')
        self._entries.append((ts, meta_matrix(meta, 'ego2global', 'StreamState'), _aug(meta), dict(frames)))
        del self._entries[:-self.k]
