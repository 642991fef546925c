"""TemporalBEVEncoder: a spatial BEV encoder plus a fusion with k ego-aligned previous BEVs.

History is a sliding window: frame t fuses its own spatial BEV with the spatial BEVs of the
previous ``num_history`` key frames of the same scene that lie within ``history_seconds``
(oldest first, missing ones masked).  In training the frames come from a clip
(``datasets.clips.ClipDataset``); at test time ``stream_history`` keeps those BEVs in a cache,
so each frame costs one spatial pass plus the fusion, and the result equals recomputing the
window from scratch.  The cache is cleared when the scene changes, when time runs backwards
(a new pass over the data) and on ``train()`` / ``eval()``.
"""
from __future__ import annotations

from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import torch
import torch.nn as nn

from ...registry import ENCODERS
from .bev_warp import relative_pose, warp_bev

__all__ = ['TemporalBEVEncoder', 'History', 'history_window_us']


class History(NamedTuple):
    """The k previous frames of each sample, oldest first (from a clip or the streaming cache)."""
    bev: torch.Tensor                    # (B, k, C, H, W) unwarped spatial BEVs, zeros where missing
    ego2global: torch.Tensor             # (B, k, 4, 4)
    bev_aug: torch.Tensor                # (B, k, 4, 4)
    valid: torch.Tensor                  # (B, k) bool
    values: Optional[torch.Tensor]       # (B, k, Cv, H, W) cached value projections (folding fusion)
    cur_values: Optional[torch.Tensor]   # (B, Cv, H, W) the current frame's, as cached


def history_window_us(history_seconds: float) -> int:
    """Largest key-frame age (µs) kept in the window: ``history_seconds`` plus half a 2 Hz step
    of slack for timestamp jitter.  One rule for clips and the streaming cache."""
    return int(round((float(history_seconds) + 0.25) * 1e6))


def meta_matrix(meta: dict, key: str, owner: str = 'TemporalBEVEncoder') -> torch.Tensor:
    """``meta[key]`` as a (4, 4) float64 pose; a missing key names the sample and the keys."""
    if key not in meta:
        raise KeyError(f"{owner}: meta of sample {meta.get('sample_token')} has no '{key}' "
                       f'(keys: {sorted(meta)}); the temporal model needs the pose of every frame')
    return torch.as_tensor(meta[key], dtype=torch.float64).reshape(4, 4)


def frame_clock(meta: dict, owner: str) -> tuple:
    """(scene_token, timestamp µs) of a streamed frame; both are needed to keep a history."""
    scene, ts = meta.get('scene_token'), meta.get('timestamp')
    if scene is None or ts is None:
        raise KeyError(f"{owner} needs meta['scene_token'] and meta['timestamp'] "
                       f"(sample {meta.get('sample_token')}, keys {sorted(meta)})")
    return scene, int(ts)


def window_entries(entries: list, ts: int, window_us: int, num_history: int) -> list:
    """The newest ``num_history`` entries (timestamp first, oldest first) no older than the window."""
    return [e for e in entries if ts - e[0] <= window_us][-num_history:]


class FrameRing:
    """The newest k frames of one scene as a contiguous (k, ...) view, oldest first, without
    stacking them every frame: each frame is written twice into 2 (k + 1) slots, so the window never
    wraps, and the next push overwrites no slot of the window read last.  Never-written slots are
    zeros.  A window is a view into the ring: valid until the push after next."""

    def __init__(self, k: int, like: torch.Tensor):
        self.k, self.n = int(k), int(k) + 1
        self.buf = like.new_zeros(2 * self.n, *like.shape)
        self.pos, self.count = 0, 0  # next write slot in [0, n); frames held (<= k)

    def push(self, frame: torch.Tensor) -> None:
        self.buf[self.pos].copy_(frame)
        self.buf[self.pos + self.n].copy_(frame)
        self.pos, self.count = (self.pos + 1) % self.n, min(self.count + 1, self.k)

    def window(self, n_valid: int) -> torch.Tensor:
        """(k, ...) the newest k slots; all but the newest ``n_valid`` read as zeros."""
        view = self.buf[self.pos + 1:self.pos + self.n]
        if n_valid < self.count:  # frames dropped from the time window: zeros, as in a clip
            view = view.clone()
            view[:self.k - n_valid] = 0
        return view


@ENCODERS.register_module()
class TemporalBEVEncoder(nn.Module):
    """``forward`` = the spatial encoder; ``align`` + ``fuse`` add the history (see module doc)."""

    def __init__(self, spatial: dict, fusion: dict, num_history: int = 4, history_seconds: float = 2.0,
                 motion: Optional[dict] = None):
        super().__init__()
        self.spatial = ENCODERS.build(spatial)
        embed = getattr(self.spatial, 'embed_dims', None)
        fusion = dict(fusion)
        fusion.setdefault('num_history', num_history)
        if embed is not None:
            fusion.setdefault('embed_dims', embed)
        if fusion['num_history'] != num_history:
            raise ValueError(f"TemporalBEVEncoder: fusion num_history={fusion['num_history']} but the "
                             f'encoder keeps num_history={num_history}; drop one of them')
        self.fusion = ENCODERS.build(fusion)
        # optional explicit motion cue on the newest frame pair, added to the fused BEV
        # (e.g. dict(type='BEVMotionCorrelation'), motion_correlation.py)
        self.motion = None
        if motion is not None:
            motion = dict(motion)
            if embed is not None:
                motion.setdefault('embed_dims', embed)
            self.motion = ENCODERS.build(motion)
        self.num_history, self.history_seconds = int(num_history), float(history_seconds)
        pc = getattr(self.spatial, 'pc_range', None)
        if pc is None or len(pc) != 6:
            raise ValueError(f'TemporalBEVEncoder: the spatial encoder {type(self.spatial).__name__} must '
                             f'expose pc_range (x_min, y_min, z_min, x_max, y_max, z_max)')
        self.bev_range = (pc[0], pc[1], pc[3], pc[4])
        self._cache: Dict[str, List[tuple]] = {}  # scene -> [(timestamp, ego2global, bev_aug)], oldest first
        self._rings: Dict[str, FrameRing] = {}  # 'bev' / 'values' -> the cached frames of the current scene
        self._last_scene: Optional[str] = None
        self._last_frame_idx: Dict[str, int] = {}

    # ----------------------------------------------------------------- pieces
    def forward(self, mlvl_feats, ego2img, img_shape, depth: Optional[dict] = None) -> torch.Tensor:
        """The spatial BEV (B, C, H, W) of one frame (``depth``: the spatial encoder's depth prior)."""
        extra = {} if depth is None else dict(depth=depth)
        return self.spatial(mlvl_feats, ego2img, img_shape, **extra)

    def bev_pos(self) -> torch.Tensor:
        return self.spatial.bev_pos()

    def relative_poses(self, hist_ego2global: torch.Tensor, hist_bev_aug: torch.Tensor,
                       cur_ego2global: torch.Tensor, cur_bev_aug: torch.Tensor) -> torch.Tensor:
        """Poses (B, k, 4, 4) / (B, 4, 4) -> prev2cur (B, k, 4, 4) float64 (``bev_warp.relative_pose``)."""
        k = hist_ego2global.shape[1]
        return relative_pose(hist_ego2global, cur_ego2global[:, None].expand(-1, k, -1, -1),
                             hist_bev_aug, cur_bev_aug[:, None].expand(-1, k, -1, -1))

    def warp(self, hist_bev: torch.Tensor, prev2cur: torch.Tensor) -> torch.Tensor:
        """hist_bev (B, k, C, H, W) warped into the current frame (zeros outside the previous raster)."""
        aligned, _ = warp_bev(hist_bev.flatten(0, 1), prev2cur.flatten(0, 1), self.bev_range, need_mask=False)
        return aligned.view_as(hist_bev)

    def align(self, hist_bev: torch.Tensor, hist_ego2global: torch.Tensor, hist_bev_aug: torch.Tensor,
              cur_ego2global: torch.Tensor, cur_bev_aug: torch.Tensor) -> torch.Tensor:
        """hist_bev (B, k, C, H, W), poses (B, k, 4, 4) / (B, 4, 4) -> warped into the current frame."""
        return self.warp(hist_bev, self.relative_poses(hist_ego2global, hist_bev_aug, cur_ego2global, cur_bev_aug))

    def fuse(self, cur_bev: torch.Tensor, aligned: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) + aligned (B, k, C, H, W) + valid (B, k) -> fused (B, C, H, W); every fusion
        ignores the frames with ``valid`` False."""
        return self.fusion(cur_bev, aligned, valid)

    @property
    def folds_alignment(self) -> bool:
        """True when the fusion reads the unwarped history at moved locations (``forward_folded``)."""
        return bool(getattr(self.fusion, 'supports_folded_alignment', False))

    def fuse_history(self, cur_bev: torch.Tensor, hist_bev: torch.Tensor, prev2cur: torch.Tensor,
                     valid: torch.Tensor, hist_values: Optional[torch.Tensor] = None,
                     need_aligned: bool = True, cur_values: Optional[torch.Tensor] = None
                     ) -> Tuple[torch.Tensor, Optional[torch.Tensor], Optional[torch.Tensor]]:
        """Fused BEV, (when ``need_aligned`` or the fusion needs it) the densely aligned history and
        (with a ``motion`` module) its flow (B, 2, H, W) in cells, else None.

        A folding fusion (TemporalSelfAttention) samples the unwarped history itself, so only the
        newest frame is warped (its offsets' input) unless a head reads the aligned history;
        ``hist_values`` are its cached per-frame value projections and ``cur_values`` the current
        frame's (both computed here when None).
        """
        if not self.folds_alignment:
            aligned = self.warp(hist_bev, prev2cur)
            fused, newest = self.fuse(cur_bev, aligned, valid), aligned[:, -1]
        else:
            aligned = self.warp(hist_bev, prev2cur) if need_aligned else None
            newest = aligned[:, -1] if aligned is not None else self.warp(hist_bev[:, -1:], prev2cur[:, -1:])[:, 0]
            if hist_values is None:
                b, k = hist_bev.shape[:2]
                hist_values = self.fusion.project_frames(hist_bev.flatten(0, 1)).view(b, k, -1, *hist_bev.shape[3:])
            fused = self.fusion.forward_folded(cur_bev, hist_values, newest, valid, prev2cur, self.bev_range, cur_values)
        flow = None
        if self.motion is not None:
            fused, flow = self.motion(cur_bev, newest, valid[:, -1], residual=fused)  # fused + motion
        return fused, aligned, flow

    # --------------------------------------------------------------- streaming
    def reset_cache(self) -> None:
        self._cache.clear()
        self._rings.clear()
        self._last_frame_idx.clear()
        self._last_scene = None

    def train(self, mode: bool = True):
        self.reset_cache()  # a cache never outlives a switch between training and inference
        return super().train(mode)

    def stream_history(self, cur_bev: torch.Tensor, metas: Sequence[dict]) -> History:
        """History of each sample from the cache, then push the current BEVs (in batch order).

        The value projections are set for a folding fusion only (else None: each frame's values are
        projected once, when it enters the cache); samples of one scene may share a batch (they are
        taken in order).  With B = 1 the history is a view into the cache (``FrameRing``): valid for
        this forward pass, not to be kept.
        """
        b, k = cur_bev.shape[0], self.num_history
        cur_values = self.fusion.project_frames(cur_bev) if self.folds_alignment else None  # cached detached
        poses = torch.eye(4, dtype=torch.float64).repeat(b, k, 1, 1)
        augs = poses.clone()
        valid = torch.zeros(b, k, dtype=torch.bool)
        current = {'bev': cur_bev.detach()}
        if cur_values is not None:
            current['values'] = cur_values.detach()
        # B > 1: each window is copied out before the next push (one copy); B = 1: the ring's view
        out = {key: t.new_empty(b, k, *t.shape[1:]) for key, t in current.items()} if b > 1 else {}
        for i, meta in enumerate(metas):  # loop over the B samples only
            entries = self._entries_for(meta)
            n = len(entries)
            for slot, (_, pose, aug) in zip(range(k - n, k), entries):
                poses[i, slot], augs[i, slot], valid[i, slot] = pose, aug, True
            for key, frames in current.items():
                if key not in self._rings:
                    self._rings[key] = FrameRing(k, frames[i])
                window = self._rings[key].window(n)
                if b > 1:
                    out[key][i].copy_(window)
                else:
                    out[key] = window[None]
                self._rings[key].push(frames[i])
            self._push(meta)
        return History(out['bev'], poses.to(cur_bev.device), augs.to(cur_bev.device), valid.to(cur_bev.device),
                       out.get('values'), cur_values)

    def _entries_for(self, meta: dict):
        scene, ts = frame_clock(meta, 'TemporalBEVEncoder streaming')
        if scene != self._last_scene:
            self.reset_cache()  # a new scene starts a fresh history
        entries = self._cache.get(scene, [])
        if entries and ts <= entries[-1][0]:
            self.reset_cache()  # time ran backwards: a new pass over the scene
            entries = []
        self._check_consecutive(meta, scene)
        entries = window_entries(entries, ts, history_window_us(self.history_seconds), self.num_history)
        self._cache[scene] = entries
        self._last_scene = scene
        return entries

    def _check_consecutive(self, meta: dict, scene: str) -> None:
        """A skipped key frame would silently change the history: refuse it (needs ``frame_idx``)."""
        idx, last = meta.get('frame_idx'), self._last_frame_idx.get(scene)
        if idx is not None and last is not None and int(idx) != last + 1 and self._cache.get(scene):
            raise RuntimeError(f'TemporalBEVEncoder streaming: scene {scene} went from key frame {last} to '
                               f'{idx}; the loader skips frames (DDP sharding by sample?). Use '
                               f'bevstack.engine.data.SceneShardSampler / build_streaming_loader')

    def _push(self, meta: dict) -> None:
        """Record the frame's clock and pose (its BEV went into the rings)."""
        if meta.get('frame_idx') is not None:
            self._last_frame_idx[meta['scene_token']] = int(meta['frame_idx'])
        entry = (int(meta['timestamp']), meta_matrix(meta, 'ego2global'),
                 meta_matrix(meta, 'bev_aug') if 'bev_aug' in meta else torch.eye(4, dtype=torch.float64))
        self._cache.setdefault(meta['scene_token'], []).append(entry)
        del self._cache[meta['scene_token']][:-self.num_history]
