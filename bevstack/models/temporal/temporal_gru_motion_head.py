"""TemporalGRUMotionHead: an observation GRU over the k past steps and now (Eq. 5), then the
``GRUMotionHead`` cascade (Eq. 6) on a velocity prior.

Design.  Each agent is observed twice over the same k + 1 steps (oldest first, now last): along its
*track*, the history BEV of step s sampled where the agent was then (moved into that frame's own
ego frame with ``prev2cur``, the unwarped ``hist_raw`` is read: no dense warp) plus that position's
offset from now, and *here*, each past BEV read where the agent is now (no track, no offsets).  The
step input is concat(F_det, F_bev,s) (Eq. 4); one observation GRU runs over both (a masked step leaves
the state untouched).  The first K - F modes start from the track's state and decode a residual on
the constant-velocity extrapolation of a velocity (``ModePrior``); the last F ("free") modes start
from the state *here* and get no prior, so neither a wrong velocity nor a lost track shifts every
forecast, and the two groups train as their own winner-takes-all terms (``loss_reg``,
``loss_reg_free``; the mode scores learn the best of all K).  The observed past comes from
``GTPast`` in training (jittered, thinned GT) and ``TrackedPast`` at test (``HistoryVelocity``'s
track, else the backtrack); the prior velocity is the GT's in training and the box's (or the
tracker's moving runner-up for a box held still) at test.
"""
from __future__ import annotations

import inspect
from typing import Dict, List, NamedTuple, Optional, Tuple

import torch
import torch.nn as nn

from ...registry import HEADS
from ..heads.bev_sampling import sample_bev
from ..heads.gru_motion_head import GRUMotionHead, require_context
from ..utils.det_common import gather_rows
from .bev_warp import points_cur2prev
from .mode_prior import ModePrior
from .observed_past import GTPast, TrackedPast
from .stream_tracking import TRACK_KEYS

__all__ = ['TemporalGRUMotionHead', 'ObservedSteps']

# options of the head before it became one design: their measured setting is the behaviour now
_REMOVED = ('train_past', 'velocity_prior', 'free_past', 'alternative_priors', 'gt_velocity_prob', 'path_features',
            'share_gru')


class ObservedSteps(NamedTuple):
    """The GRU's view of the k + 1 steps: y (A, S, Cq + C), mask (A, S) bool, offsets (A, S, 2) from now (m)."""
    y: torch.Tensor
    mask: torch.Tensor
    offsets: torch.Tensor


def _check_cascade(cascade: dict) -> None:
    """A TypeError naming the arguments neither the head nor ``GRUMotionHead`` takes."""
    accepted = [k for k in inspect.signature(GRUMotionHead).parameters]
    unknown = sorted(set(cascade) - set(accepted))
    if unknown:
        removed = [k for k in unknown if k in _REMOVED]
        hint = (f'; {removed} were options before the head became one design (docs/temporal.md): delete them'
                if removed else '')
        raise TypeError(f'TemporalGRUMotionHead: unknown arguments {unknown}; it takes past_steps, step_seconds, '
                        f'free_modes, past_noise, past_drop and the GRUMotionHead arguments {accepted}{hint}')


def _offsets(centers: List[torch.Tensor], past: List[torch.Tensor]) -> torch.Tensor:
    """Per sample centres (A_b, 2) and past positions (A_b, k, 2) -> (sum A_b, k + 1, 2) offsets
    from the current centre (0 for the current step)."""
    offs = [torch.cat([p - c.detach()[:, None], torch.zeros_like(c)[:, None]], 1) for c, p in zip(centers, past)]
    return torch.cat(offs).detach()


@HEADS.register_module()
class TemporalGRUMotionHead(nn.Module):
    """Agents' (query, track over k past steps + now) -> (A, K, T, 2) trajectories + (A, K) logits.

    ``cascade``: the ``GRUMotionHead`` arguments (pc_range, query_dims, bev_channels, hidden_dims,
    num_modes, fut_steps, loss weights); ``past_noise`` / ``past_drop`` make the GT past look tracked.
    """

    requires = ('det',)
    reads_aligned_history = False  # it samples the unwarped history at moved positions instead

    def __init__(self, past_steps: int = 4, step_seconds: float = 0.5, free_modes: int = 3,
                 past_noise: float = 0.3, past_drop: float = 0.1, **cascade):
        super().__init__()
        _check_cascade(cascade)
        self.base = GRUMotionHead(**cascade)
        hidden = self.base.hidden_dims
        self.past_steps = int(past_steps)
        self.step_embed = nn.Embedding(past_steps + 1, hidden)
        self.obs_gru = nn.GRUCell(hidden, hidden)  # Eq. (5) over the observed steps
        self.offset_proj = nn.Linear(2, hidden)  # a step's position relative to now (metres / 10)
        self.prior = ModePrior(self.base.num_modes, free_modes, self.base.fut_steps, step_seconds)
        self.gt_past = GTPast(past_steps, past_noise, past_drop)
        self.tracked_past = TrackedPast(past_steps, step_seconds)

    # ------------------------------------------------------------------ forward
    def forward(self, track: ObservedSteps, here: ObservedSteps,
                velocity: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The agents observed along their track and where they are now, velocity (A, 2) m/s
        -> trajectories (A, K, T, 2) (offsets from the centre) and mode logits (A, K)."""
        x = torch.cat([self._step_inputs(track), self._step_inputs(here)])  # one GRU pass over both
        both = self._observe(x, torch.cat([track.mask, here.mask]))  # (2A, D)
        h_track, h_here = both[:len(track.y)], both[len(track.y):]
        is_free = self.prior.is_free(both.device)[None, :, None]
        h = torch.where(is_free, h_here[:, None], h_track[:, None])  # (A, K, D)
        prior = self.prior.offsets(velocity, h)
        trajs, logits = self.base.rollout(h)
        return trajs + prior, logits

    def _step_inputs(self, steps: ObservedSteps) -> torch.Tensor:
        """The GRU inputs of the observed steps (A, S, D)."""
        a, s = steps.y.shape[:2]
        if s != self.past_steps + 1 or tuple(steps.mask.shape) != (a, s) or steps.offsets.shape[:2] != (a, s):
            raise ValueError(f'TemporalGRUMotionHead: expected y (A, {self.past_steps + 1}, C) with a matching mask '
                             f'and offsets, got {tuple(steps.y.shape)}, {tuple(steps.mask.shape)} and '
                             f'{tuple(steps.offsets.shape)}')
        x = self.base.input_proj(steps.y) + self.step_embed.weight[None]  # (A, S, D)
        return x + self.offset_proj(steps.offsets.to(x.dtype) / 10.0)

    def _observe(self, x: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        """Eq. (5) over the valid observed steps: inputs (A, S, D), mask (A, S) -> hidden (A, D)."""
        h = x.new_zeros(len(x), self.base.hidden_dims)
        for t in range(x.shape[1]):  # the k observed steps, then now
            h = torch.where(step_mask[:, t, None], self.obs_gru(x[:, t], h), h)
        return h

    # ----------------------------------------------------------------- features
    def observed_steps(self, bev: torch.Tensor, temporal: dict, queries: List[torch.Tensor],
                       centers: List[torch.Tensor], past_xy: List[torch.Tensor],
                       past_mask: List[torch.Tensor]) -> Tuple[ObservedSteps, ObservedSteps]:
        """Per sample queries (A_b, Cq), centres (A_b, 2), past positions (A_b, k, 2) and masks
        (A_b, k) -> the steps along the track and the steps read where each agent is now."""
        now = [torch.cat([q, sample_bev(bev[i:i + 1], c[None].detach(), self.base.bev_range)[0]], -1)
               for i, (q, c) in enumerate(zip(queries, centers))]  # over the B samples
        y_now = torch.cat(now)[:, None]  # (sum A_b, 1, Cq + C)
        y_past, m_past = self._past_features(temporal, queries, past_xy, past_mask)
        ones = m_past.new_ones(len(m_past), 1)
        track = ObservedSteps(torch.cat([y_past, y_now], 1), torch.cat([m_past, ones], 1), _offsets(centers, past_xy))
        spot = [c.detach()[:, None].expand(-1, self.past_steps, -1) for c in centers]  # (A_b, k, 2)
        every = [torch.ones(len(c), self.past_steps, dtype=torch.bool, device=c.device) for c in centers]
        y_here, m_here = self._past_features(temporal, queries, spot, every)
        here = ObservedSteps(torch.cat([y_here, y_now], 1), torch.cat([m_here, ones], 1),
                             torch.zeros_like(track.offsets))
        return track, here

    def _past_features(self, temporal: dict, queries: List[torch.Tensor], past_xy: List[torch.Tensor],
                       past_mask: List[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        """The k past steps: (sum A_b, k, Cq + C) and their mask (sum A_b, k)."""
        hist, valid = temporal['hist_raw'], temporal['hist_valid']  # (B, k, C, H, W), (B, k)
        ys, masks = [], []
        for i, (q, p, m) in enumerate(zip(queries, past_xy, past_mask)):  # over the B samples
            p_prev = points_cur2prev(p.detach(), temporal['prev2cur'][i])  # (A, k, 2) in each frame s
            f_past = sample_bev(hist[i], p_prev.transpose(0, 1), self.base.bev_range).transpose(0, 1)  # (A, k, C)
            ys.append(torch.cat([q[:, None].expand(-1, f_past.shape[1], -1), f_past], -1))
            masks.append(m.bool() & valid[i][None].bool())
        return torch.cat(ys), torch.cat(masks)

    def _temporal(self, batch: Optional[dict]) -> dict:
        temporal = (batch or {}).get('temporal')
        if temporal is None:
            raise KeyError("TemporalGRUMotionHead needs batch['temporal'] (aligned history BEVs): use "
                           "model.type='TemporalMultiTaskBEVDetector' with a TemporalBEVEncoder")
        if temporal['hist_raw'].shape[1] != self.past_steps:
            raise ValueError(f"TemporalGRUMotionHead: past_steps={self.past_steps} but the encoder keeps "
                             f"{temporal['hist_raw'].shape[1]} history frames; set them equal")
        return temporal

    # --------------------------------------------------------------------- loss
    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """The two groups' winner-takes-all losses on the matched agents (see the module doc)."""
        ctx = require_context(context, ('det.queries', 'det.boxes', 'det.assign'), 'TemporalGRUMotionHead')
        temporal, assign = self._temporal(batch), ctx['det.assign']
        gt, mask = self.base.matched_targets(batch, assign)
        boxes = [self.prior.train_velocity(ctx['det.boxes'][i, p], batch, i, g) for i, (p, g) in enumerate(assign)]
        queries = [ctx['det.queries'][i, p] for i, (p, _) in enumerate(assign)]
        centers = [b[:, :2] for b in boxes]
        past, pmask = self.gt_past(centers, batch, assign)
        trajs, logits = self(*self.observed_steps(bev, temporal, queries, centers, past, pmask),
                             torch.cat(boxes)[:, 7:9])
        return self.grouped_wta_loss(trajs, logits, gt, mask)

    def grouped_wta_loss(self, trajs: torch.Tensor, logits: torch.Tensor, gt: torch.Tensor,
                         mask: torch.Tensor) -> Dict[str, torch.Tensor]:
        """``GRUMotionHead.wta_loss`` with the prior modes and the free ones as two winner-takes-all
        groups (each always learns); the mode logits learn the best of all K."""
        p, wta = self.prior.prior_modes, self.base.wta_loss
        losses = wta(trajs, logits, gt, mask)
        losses['loss_reg'] = wta(trajs[:, :p], logits[:, :p], gt, mask)['loss_reg']
        losses['loss_reg_free'] = wta(trajs[:, p:], logits[:, p:], gt, mask)['loss_reg']
        return losses

    # ------------------------------------------------------------------ predict
    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: Optional[dict] = None,
                context: Optional[dict] = None) -> List[Dict[str, torch.Tensor]]:
        """Per sample ``trajs`` (K, n_modes, T, 2) and ``traj_scores`` (K, n_modes) of the kept boxes."""
        ctx = require_context(context, ('det.queries', 'det.boxes', 'det.keep'), 'TemporalGRUMotionHead')
        keep = ctx['det.keep']
        boxes = [ctx['det.boxes'][i, q] for i, q in enumerate(keep)]
        queries = [ctx['det.queries'][i, q] for i, q in enumerate(keep)]
        trajs, logits = self.forecast(bev, self._temporal(batch), boxes, queries, ctx)
        sizes = [q.numel() for q in keep]
        return [dict(trajs=t.float(), traj_scores=s.float())
                for t, s in zip(trajs.split(sizes), logits.softmax(-1).split(sizes))]

    def decode(self, bev: torch.Tensor, batch: Optional[dict] = None,
               context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Fixed size, tensors only: ``trajs`` (B, K, n_modes, T, 2) and ``traj_scores`` (B, K, n_modes) of
        every decoded box (``det.index``); the tracks, when present, are (B, K, ...) tensors over those rows
        (``stream_tracking.track_decoded``)."""
        ctx = require_context(context, ('det.queries', 'det.boxes', 'det.index'), 'TemporalGRUMotionHead')
        index = ctx['det.index']
        boxes, queries = gather_rows(ctx['det.boxes'], index), gather_rows(ctx['det.queries'], index)  # (B, K, .)
        return self.decode_rows(bev, self._temporal(batch), boxes, queries, ctx)

    def decode_rows(self, bev: torch.Tensor, temporal: dict, boxes: torch.Tensor, queries: torch.Tensor,
                    context: dict) -> Dict[str, torch.Tensor]:
        """``decode`` from the decoded rows: boxes (B, K, 9), queries (B, K, Cq) (the streaming export's
        motion graph)."""
        b, k = boxes.shape[:2]
        tracks = {f'det.{key}': list(context[f'det.{key}'].unbind(0)) for key in TRACK_KEYS if f'det.{key}' in context}
        trajs, logits = self.forecast(bev, temporal, list(boxes.unbind(0)), list(queries.unbind(0)), tracks)
        return dict(trajs=trajs.view(b, k, *trajs.shape[1:]).float(),
                    traj_scores=logits.softmax(-1).view(b, k, -1).float())

    def forecast(self, bev: torch.Tensor, temporal: dict, boxes: List[torch.Tensor], queries: List[torch.Tensor],
                 context: dict) -> Tuple[torch.Tensor, torch.Tensor]:
        """Per sample boxes (A_b, 9) and queries (A_b, Cq) -> trajectories (sum A_b, K, T, 2) and mode
        logits, observing the tracked past (``det.track_past`` in ``context``, else the backtrack)."""
        past, pmask = self.tracked_past(boxes, context)
        centers = [b[:, :2] for b in boxes]
        return self(*self.observed_steps(bev, temporal, queries, centers, past, pmask),
                    self.prior.test_velocity(boxes, context))
