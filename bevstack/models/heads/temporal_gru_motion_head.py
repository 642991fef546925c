"""TemporalGRUMotionHead: Eq. (5) first over the k observed steps, then the future cascade (Eq. 6).

Per agent and observed step s (oldest first, the current frame last) the input is
y_s = concat(F_det, F_bev,s(p_s)) (Eq. 4): the detection query and the history BEV of step s
sampled at the agent's position p_s at that step (the fused BEV at the centre for the current
step).  p_s is moved into frame s's own ego frame with ``prev2cur`` and the *unwarped* history
``batch['temporal']['hist_raw']`` is read there, so no dense warp of the history is needed.  An observation GRU runs over the valid steps
(a masked step leaves the hidden state untouched), and its state seeds the cascaded per-step
GRU cells and decoders of :class:`GRUMotionHead` (reused by composition, same losses).
Past positions: in training the matched GT's ``gt_past`` offsets (teacher forcing, masked with
``gt_past_mask``) or, with ``train_past='velocity'`` (as at inference), the constant-velocity
backtrack of the predicted box; ``past_noise`` (m, per axis) and ``past_drop`` (per step) make the
GT past look like tracked detections.  At inference the past is the tracked past centres
(``context['det.track_past']`` from ``HistoryVelocity``, streaming) where a box has any, else the
backtrack.  Each step's input also carries its offset from the current
centre, so the GRU sees the observed motion itself.  ``velocity_prior``: the decoded trajectory is
a residual on the box velocity's constant-velocity extrapolation (future steps ``step_seconds`` apart).
``free_modes``: the last that many modes get no velocity prior (they learn the motion from the
observed steps and the features alone) and train as their own winner-takes-all group
(``loss_reg_free``), so a wrong tracked velocity does not shift every mode.
``free_past='here'``: the free modes observe each past frame's BEV where the agent is *now* (no
track, no offsets) instead of the tracked past, so a lost track does not steer them either; the
history can tell them whether the spot was empty before (a car that drove in) or held the car all along.
``alternative_priors``: at inference, an agent the tracker holds still (zero velocity) gets the
tracker's best moving runner-up (``context['det.velocity_alternatives']`` from
``HistoryVelocity(alternatives=...)``) as the prior of all its prior modes, where it has one: the
free modes already cover standing still, and a far mover's lost track is often that runner-up.
Training is unchanged.
``gt_velocity_prob``: in training, that share of the agents take the matched GT's velocity instead
of the predicted one (for the backtrack and the prior), as a model whose test-time velocities come
from the detection history (``HistoryVelocity``) sees for the boxes it tracks.
``path_features``: each future step's GRU input also gets the fused BEV sampled where that mode's
trajectory is at the time (prior included), so the cascade sees the road ahead of the agent, not only
the cell it stands on.
"""
from __future__ import annotations

from typing import Callable, Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn

from ...registry import HEADS
from ..temporal.bev_warp import points_cur2prev
from .bev_sampling import sample_bev
from .gru_motion_head import GRUMotionHead

__all__ = ['TemporalGRUMotionHead']


def _offsets(centers: List[torch.Tensor], past: List[torch.Tensor]) -> torch.Tensor:
    """Per sample centres (A_b, 2) and past positions (A_b, k, 2) -> (sum A_b, k + 1, 2) offsets
    from the current centre (0 for the current step)."""
    offs = [torch.cat([p - c.detach()[:, None], torch.zeros_like(c)[:, None]], 1) for c, p in zip(centers, past)]
    return torch.cat(offs).detach()


@HEADS.register_module()
class TemporalGRUMotionHead(nn.Module):
    """Agents' (query, positions over k past steps + now) -> (A, K, T, 2) trajectories + (A, K) logits."""

    requires = ('det',)
    reads_aligned_history = False  # it samples the unwarped history at moved positions instead

    def __init__(self, pc_range: Sequence[float], query_dims: int = 256, bev_channels: int = 256,
                 hidden_dims: int = 256, num_modes: int = 6, fut_steps: int = 12, past_steps: int = 4,
                 step_seconds: float = 0.5, train_past: str = 'gt', share_gru: bool = False,
                 velocity_prior: bool = False, free_modes: int = 0, gt_velocity_prob: float = 0.0,
                 past_noise: float = 0.0, past_drop: float = 0.0, path_features: bool = False,
                 free_past: str = 'track', alternative_priors: bool = False,
                 loss_reg_weight: float = 1.0, loss_cls_weight: float = 0.5):
        super().__init__()
        if not 0 <= free_modes < num_modes or (free_modes and not velocity_prior):
            raise ValueError(f'TemporalGRUMotionHead: free_modes={free_modes} must be in [0, num_modes) = '
                             f'[0, {num_modes}) and needs velocity_prior=True (free of that prior)')
        for key, val in (('gt_velocity_prob', gt_velocity_prob), ('past_drop', past_drop)):
            if not 0.0 <= val <= 1.0:
                raise ValueError(f'TemporalGRUMotionHead: {key} must be in [0, 1], got {val}')
        if past_noise < 0:
            raise ValueError(f'TemporalGRUMotionHead: past_noise must be >= 0 (metres), got {past_noise}')
        if free_past not in ('track', 'here') or (free_past == 'here' and not free_modes):
            raise ValueError(f"TemporalGRUMotionHead: free_past must be 'track' or 'here' (which needs "
                             f"free_modes > 0), got {free_past!r} with free_modes={free_modes}")
        if alternative_priors and not free_modes:
            raise ValueError('TemporalGRUMotionHead: alternative_priors needs free_modes > 0 (they cover standing '
                             'still while the prior modes follow the runner-up)')
        if train_past not in ('gt', 'velocity'):
            raise ValueError(f"TemporalGRUMotionHead: train_past must be 'gt' or 'velocity', got {train_past!r}")
        self.base = GRUMotionHead(pc_range, query_dims, bev_channels, hidden_dims, num_modes, fut_steps,
                                  share_gru, loss_reg_weight, loss_cls_weight)
        self.past_steps, self.step_seconds, self.train_past = int(past_steps), float(step_seconds), train_past
        self.step_embed = nn.Embedding(past_steps + 1, hidden_dims)
        self.obs_gru = nn.GRUCell(hidden_dims, hidden_dims)  # Eq. (5) over the observed steps
        self.offset_proj = nn.Linear(2, hidden_dims)  # a step's position relative to now (metres / 10)
        self.velocity_prior = bool(velocity_prior)
        self.prior_modes = num_modes - int(free_modes)  # modes 0..prior_modes-1 extrapolate the velocity
        self.gt_velocity_prob = float(gt_velocity_prob)
        self.past_noise, self.past_drop = float(past_noise), float(past_drop)
        # the BEV where a mode's trajectory is at each future step (path_features)
        self.path_proj = nn.Linear(bev_channels, hidden_dims) if path_features else None
        self.free_past = free_past
        self.alternative_priors = bool(alternative_priors)

    # ------------------------------------------------------------------ forward
    def forward(self, y_steps: torch.Tensor, step_mask: torch.Tensor, offsets: Optional[torch.Tensor] = None,
                velocity: Optional[torch.Tensor] = None,
                path_lookup: Optional[Callable[[torch.Tensor], torch.Tensor]] = None,
                free_steps: Optional[Tuple[torch.Tensor, torch.Tensor]] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """y_steps (A, S, Cq + C_bev), step_mask (A, S) bool (S = past_steps + 1, current last),
        offsets (A, S, 2) each step's position minus the current one (m), velocity (A, 2) m/s
        (used with ``velocity_prior``), path_lookup (A, K, 2) offsets from the agents' centres ->
        (A, K, C_bev) BEV features (used with ``path_features``), free_steps (y, mask) like y_steps /
        step_mask but read where the agent is now (what the free modes observe with
        ``free_past='here'``) -> trajectories (A, K, T, 2) and mode logits (A, K)."""
        if self.free_past == 'here':
            if free_steps is None:
                raise ValueError("TemporalGRUMotionHead(free_past='here'): forward needs free_steps (the "
                                 "history read where each agent is now)")
            y_here, mask_here = free_steps
            x_here = self._step_inputs(y_here, mask_here, torch.zeros_like(y_here[..., :2]))  # offsets 0: now
            x = torch.cat([self._step_inputs(y_steps, step_mask, offsets), x_here])  # one GRU pass over both
            both = self._observe(x, torch.cat([step_mask, mask_here]))  # (2A, D)
            h, h_free = both[:len(y_steps)], both[len(y_steps):]
            h = torch.where(self._is_free(h.device)[None, :, None], h_free[:, None], h[:, None])  # (A, K, D)
        else:
            h = self._observe(self._step_inputs(y_steps, step_mask, offsets), step_mask)  # (A, D)
        prior = self._prior(velocity, h) if self.velocity_prior and velocity is not None else None
        trajs, logits = self._rollout(h, prior, path_lookup if self.path_proj is not None else None)
        return (trajs if prior is None else trajs + prior), logits

    def _step_inputs(self, y_steps: torch.Tensor, step_mask: torch.Tensor,
                     offsets: Optional[torch.Tensor]) -> torch.Tensor:
        """The GRU inputs of the observed steps: (A, S, C), (A, S), (A, S, 2) or None -> (A, S, D)."""
        a, s = y_steps.shape[:2]
        if s != self.past_steps + 1 or tuple(step_mask.shape) != (a, s):
            raise ValueError(f'TemporalGRUMotionHead: expected y_steps (A, {self.past_steps + 1}, C) and a '
                             f'matching mask, got {tuple(y_steps.shape)} and {tuple(step_mask.shape)}')
        x = self.base.input_proj(y_steps) + self.step_embed.weight[None]  # (A, S, D)
        if offsets is not None:
            x = x + self.offset_proj(offsets.to(x.dtype) / 10.0)
        return x

    def _observe(self, x: torch.Tensor, step_mask: torch.Tensor) -> torch.Tensor:
        """Eq. (5) over the valid observed steps: inputs (A, S, D), mask (A, S) -> hidden (A, D)."""
        h = x.new_zeros(len(x), self.base.hidden_dims)
        for t in range(x.shape[1]):  # the k observed steps, then now
            h = torch.where(step_mask[:, t, None], self.obs_gru(x[:, t], h), h)
        return h

    def _is_free(self, device) -> torch.Tensor:
        """(K,) bool: the modes without the velocity prior (the last ``free_modes``)."""
        return torch.arange(self.base.num_modes, device=device) >= self.prior_modes

    def _prior(self, velocity: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """(A, 2) m/s -> (A, K, T, 2) constant-velocity offsets; zero for the free modes."""
        base = self.base
        t_fut = torch.arange(1, base.fut_steps + 1, device=like.device, dtype=like.dtype) * self.step_seconds
        cv = velocity.detach().to(like.dtype)[:, None, None] * t_fut[None, None, :, None]  # (A, 1, T, 2)
        return cv * (~self._is_free(like.device)).to(like.dtype)[None, :, None, None]  # the free modes get none

    def _rollout(self, x: torch.Tensor, prior: Optional[torch.Tensor] = None,
                 path_lookup: Optional[Callable[[torch.Tensor], torch.Tensor]] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """The cascade of GRUMotionHead.forward (Eq. 5-6) from the observed summary x (A, D), or one
        per mode (A, K, D); with ``path_lookup`` each step also reads the BEV where the mode is then
        (prior (A, K, T, 2) added)."""
        base, a, k = self.base, x.shape[0], self.base.num_modes
        x = x[:, None].expand(-1, k, -1) if x.dim() == 2 else x  # (A, K, D)
        d = x.shape[-1]  # explicit sizes: a frame without agents (a = 0) has no -1 to infer
        h = (torch.tanh(base.init_hidden(x)) + base.mode_embed.weight[None]).reshape(a * k, base.hidden_dims)
        x = x.reshape(a * k, d)
        pos = x.new_zeros(a * k, 2)
        steps = []
        for t in range(base.fut_steps):
            inp = x + base.pos_proj(pos)
            if path_lookup is not None:
                where = pos.detach().view(a, k, 2)
                if prior is not None and t > 0:
                    where = where + prior[:, :, t - 1]
                inp = inp + self.path_proj(path_lookup(where).to(inp.dtype)).reshape(a * k, d)
            h = base.grus[min(t, len(base.grus) - 1)](inp, h)
            pos = pos + base.decoders[t](h)
            steps.append(pos)
        return torch.stack(steps, 1).view(a, k, base.fut_steps, 2), base.mode_cls(h).view(a, k)

    def bev_on_path(self, bev: torch.Tensor, centers: List[torch.Tensor]) -> Callable[[torch.Tensor], torch.Tensor]:
        """Per sample centres (A_b, 2) -> a function (sum A_b, K, 2) offsets -> (sum A_b, K, C) of
        the fused BEV (B, C, H, W) sampled there."""
        rng, sizes = self.base._bev_range(), [len(c) for c in centers]
        anchors = [c.detach() for c in centers]

        def lookup(offsets: torch.Tensor) -> torch.Tensor:
            out = [sample_bev(bev[i:i + 1], (c[:, None] + o)[None], rng)[0]  # (A_b, K, C)
                   for i, (c, o) in enumerate(zip(anchors, offsets.split(sizes)))]  # over the B samples
            return torch.cat(out)
        return lookup

    # ----------------------------------------------------------------- features
    def step_features(self, bev: torch.Tensor, temporal: dict, queries: List[torch.Tensor],
                      centers: List[torch.Tensor], past_xy: List[torch.Tensor],
                      past_mask: List[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        """Per sample queries (A_b, Cq), centres (A_b, 2), past positions (A_b, k, 2) and masks
        (A_b, k) -> y_steps (sum A_b, k + 1, Cq + C) and step_mask (sum A_b, k + 1)."""
        rng, now = self.base._bev_range(), []
        for i, (q, c) in enumerate(zip(queries, centers)):  # over the B samples
            f_now = sample_bev(bev[i:i + 1], c[None].detach(), rng)[0]  # (A, C)
            now.append(torch.cat([q, f_now], -1))
        y_past, m_past = self._past_features(temporal, queries, past_xy, past_mask)
        y_now = torch.cat(now)[:, None]  # (sum A_b, 1, Cq + C)
        return torch.cat([y_past, y_now], 1), torch.cat([m_past, m_past.new_ones(len(m_past), 1)], 1)

    def _past_features(self, temporal: dict, queries: List[torch.Tensor], past_xy: List[torch.Tensor],
                       past_mask: List[torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        """The k past steps of ``step_features``: (sum A_b, k, Cq + C) and their mask (sum A_b, k)."""
        hist, valid = temporal['hist_raw'], temporal['hist_valid']  # (B, k, C, H, W), (B, k)
        rng, ys, masks = self.base._bev_range(), [], []
        for i, (q, p, m) in enumerate(zip(queries, past_xy, past_mask)):  # over the B samples
            p_prev = points_cur2prev(p.detach(), temporal['prev2cur'][i])  # (A, k, 2) in each frame s
            f_past = sample_bev(hist[i], p_prev.transpose(0, 1), rng).transpose(0, 1)  # (A, k, C)
            ys.append(torch.cat([q[:, None].expand(-1, f_past.shape[1], -1), f_past], -1))
            masks.append(m.bool() & valid[i][None].bool())
        return torch.cat(ys), torch.cat(masks)

    def _free_steps(self, y_steps: torch.Tensor, step_mask: torch.Tensor, temporal: dict,
                    queries: List[torch.Tensor], centers: List[torch.Tensor]) -> Optional[Tuple[torch.Tensor, torch.Tensor]]:
        """With ``free_past='here'``: ``step_features`` (y_steps, step_mask) with the past steps read
        where each agent is now (the current step is reused)."""
        if self.free_past != 'here':
            return None
        here = [c.detach()[:, None].expand(-1, self.past_steps, -1) for c in centers]  # (A_b, k, 2)
        every = [torch.ones(len(c), self.past_steps, dtype=torch.bool, device=c.device) for c in centers]
        y_past, m_past = self._past_features(temporal, queries, here, every)
        return torch.cat([y_past, y_steps[:, -1:]], 1), torch.cat([m_past, step_mask[:, -1:]], 1)

    def _temporal(self, batch: dict) -> dict:
        temporal = (batch or {}).get('temporal')
        if temporal is None:
            raise KeyError("TemporalGRUMotionHead needs batch['temporal'] (aligned history BEVs): use "
                           "model.type='TemporalMultiTaskBEVDetector' with a TemporalBEVEncoder")
        if temporal['hist_raw'].shape[1] != self.past_steps:
            raise ValueError(f"TemporalGRUMotionHead: past_steps={self.past_steps} but the encoder keeps "
                             f"{temporal['hist_raw'].shape[1]} history frames; set them equal")
        return temporal

    def _backtrack(self, boxes: torch.Tensor) -> torch.Tensor:
        """(A, 9) boxes -> (A, k, 2) constant-velocity positions at the k past steps (oldest first)."""
        ago = torch.arange(self.past_steps, 0, -1, device=boxes.device, dtype=boxes.dtype) * self.step_seconds
        return boxes[:, None, :2] - ago[None, :, None] * boxes[:, None, 7:9]

    def _train_velocity(self, boxes: torch.Tensor, batch: dict, i: int, gt_idx: torch.Tensor) -> torch.Tensor:
        """Matched boxes (A, 9) of sample i; with ``gt_velocity_prob`` some take their GT's (vx, vy)."""
        if self.gt_velocity_prob <= 0 or 'gt_boxes' not in batch:
            return boxes
        gt_vel = batch['gt_boxes'][i][gt_idx][:, 7:9].to(boxes)
        use = torch.rand(len(boxes), device=boxes.device) < self.gt_velocity_prob
        out = boxes.clone()
        out[:, 7:9] = torch.where(use[:, None] & torch.isfinite(gt_vel), gt_vel, boxes[:, 7:9])
        return out

    def _gt_past(self, centers: List[torch.Tensor], batch: dict, assign) -> Tuple[list, list]:
        """The matched GTs' past positions (A_b, k, 2) and masks (A_b, k), jittered and thinned by
        ``past_noise`` / ``past_drop`` as tracked detections are."""
        past, pmask = [], []
        for i, (c, (_, g)) in enumerate(zip(centers, assign)):
            p = c.detach()[:, None] + batch['gt_past'][i][g][:, -self.past_steps:].to(c)
            m = batch['gt_past_mask'][i][g][:, -self.past_steps:].to(c.device).bool()
            if self.past_noise > 0:
                p = p + torch.randn_like(p) * self.past_noise
            if self.past_drop > 0:
                m = m & (torch.rand(m.shape, device=m.device) >= self.past_drop)
            past.append(p)
            pmask.append(m)
        return past, pmask

    def _predict_past(self, boxes: List[torch.Tensor], context: dict) -> Tuple[list, list]:
        """Tracked past centres where a box has any (``context['det.track_past']``), else the
        constant-velocity backtrack (all steps valid)."""
        tracks, masks = context.get('det.track_past'), context.get('det.track_past_mask')
        past, pmask = [], []
        for i, b in enumerate(boxes):
            p, m = self._backtrack(b), torch.ones(len(b), self.past_steps, dtype=torch.bool, device=b.device)
            if tracks is not None:
                t, tm = self._newest_steps(tracks[i].to(p), masks[i].to(b.device).bool())  # (A, k, 2), (A, k)
                tracked = tm.any(1)
                p = torch.where(tracked[:, None, None], t, p)
                m = torch.where(tracked[:, None], tm, m)
            past.append(p)
            pmask.append(m)
        return past, pmask

    def _newest_steps(self, track: torch.Tensor, mask: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """The newest ``past_steps`` slots of an oldest-first track (A, F, 2) / (A, F); a shorter
        track is padded with masked steps in front."""
        if track.dim() != 3 or mask.shape != track.shape[:2]:
            raise ValueError(f'TemporalGRUMotionHead: det.track_past (A, F, 2) and its mask (A, F) expected, '
                             f'got {tuple(track.shape)} and {tuple(mask.shape)}')
        pad = self.past_steps - track.shape[1]
        if pad <= 0:
            return track[:, -self.past_steps:], mask[:, -self.past_steps:]
        return (torch.cat([track.new_zeros(len(track), pad, 2), track], 1),
                torch.cat([mask.new_zeros(len(mask), pad), mask], 1))

    def _prior_velocity(self, boxes: List[torch.Tensor], context: dict) -> torch.Tensor:
        """Per sample boxes (A_b, 9) -> (sum A_b, 2): the box velocity, or the tracker's first
        runner-up (``det.velocity_alternatives``) where the box is held still and has one."""
        vel = torch.cat(boxes)[:, 7:9]
        alts, masks = context.get('det.velocity_alternatives'), context.get('det.velocity_alternatives_mask')
        if alts is None or masks is None:
            return vel
        alt, ok = torch.cat(alts).to(vel), torch.cat(masks).to(vel.device).bool()  # (A, n, 2), (A, n)
        if alt.dim() != 3 or len(alt) != len(vel) or ok.shape != alt.shape[:2] or alt.shape[1] < 1:
            raise ValueError(f'TemporalGRUMotionHead: det.velocity_alternatives (A={len(vel)}, n >= 1, 2) and its '
                             f'mask (A, n) expected, got {tuple(alt.shape)} and {tuple(ok.shape)}')
        still = vel.abs().amax(-1) == 0                                            # (A,) held still
        return torch.where((still & ok[:, 0])[:, None], alt[:, 0], vel)

    # --------------------------------------------------------------------- loss
    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """GRUMotionHead's winner-takes-all losses on the matched agents."""
        ctx = self.base._need(context, ('det.queries', 'det.boxes', 'det.assign'))
        temporal = self._temporal(batch)
        needed = ('gt_traj', 'gt_traj_mask') + (('gt_past', 'gt_past_mask') if self.train_past == 'gt' else ())
        for key in needed:
            if key not in batch:
                raise KeyError(f"TemporalGRUMotionHead.loss: batch has no '{key}' (keys: {sorted(batch)})")
        assign = ctx['det.assign']
        boxes = [self._train_velocity(ctx['det.boxes'][i, p], batch, i, g) for i, (p, g) in enumerate(assign)]
        queries = [ctx['det.queries'][i, p] for i, (p, _) in enumerate(assign)]
        centers = [b[:, :2] for b in boxes]
        if self.train_past == 'gt':
            past, pmask = self._gt_past(centers, batch, assign)
        else:
            past = [self._backtrack(b.detach()) for b in boxes]
            pmask = [torch.ones(p.shape[:2], dtype=torch.bool, device=p.device) for p in past]
        gt = torch.cat([batch['gt_traj'][i][g] for i, (_, g) in enumerate(assign)])  # (A, T, 2)
        mask = torch.cat([batch['gt_traj_mask'][i][g] for i, (_, g) in enumerate(assign)]).to(gt.dtype)
        if gt.shape[1] != self.base.fut_steps:
            raise ValueError(f'TemporalGRUMotionHead: gt_traj has {gt.shape[1]} future steps, the head '
                             f'predicts {self.base.fut_steps}; set heads.motion.fut_steps to match')
        y, step_mask = self.step_features(bev, temporal, queries, centers, past, pmask)
        trajs, logits = self(y, step_mask, _offsets(centers, past), torch.cat(boxes)[:, 7:9],
                             self.bev_on_path(bev, centers) if self.path_proj is not None else None,
                             self._free_steps(y, step_mask, temporal, queries, centers))
        return self._grouped_wta(trajs, logits, gt, mask)

    def _grouped_wta(self, trajs, logits, gt, mask) -> Dict[str, torch.Tensor]:
        """GRUMotionHead's losses; with ``free_modes`` the prior modes and the free ones are two
        winner-takes-all groups (each always learns), the mode logits learn the best of all."""
        losses = self.base._wta_losses(trajs, logits, gt, mask)
        p = self.prior_modes
        if p < self.base.num_modes:
            losses['loss_reg'] = self.base._wta_losses(trajs[:, :p], logits[:, :p], gt, mask)['loss_reg']
            losses['loss_reg_free'] = self.base._wta_losses(trajs[:, p:], logits[:, p:], gt, mask)['loss_reg']
        return losses

    # ------------------------------------------------------------------ predict
    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: Optional[dict] = None,
                context: Optional[dict] = None) -> List[Dict[str, torch.Tensor]]:
        """Per sample ``trajs`` (K, n_modes, T, 2) and ``traj_scores`` (K, n_modes) of the kept boxes."""
        ctx = self.base._need(context, ('det.queries', 'det.boxes', 'det.keep'))
        temporal = self._temporal(batch)
        keep = ctx['det.keep']
        boxes = [ctx['det.boxes'][i, q] for i, q in enumerate(keep)]
        queries = [ctx['det.queries'][i, q] for i, q in enumerate(keep)]
        past, pmask = self._predict_past(boxes, context)
        centers = [b[:, :2] for b in boxes]
        y, step_mask = self.step_features(bev, temporal, queries, centers, past, pmask)
        velocity = self._prior_velocity(boxes, context) if self.alternative_priors else torch.cat(boxes)[:, 7:9]
        trajs, logits = self(y, step_mask, _offsets(centers, past), velocity,
                             self.bev_on_path(bev, centers) if self.path_proj is not None else None,
                             self._free_steps(y, step_mask, temporal, queries, centers))
        sizes = [q.numel() for q in keep]
        return [dict(trajs=t.float(), traj_scores=s.float())
                for t, s in zip(trajs.split(sizes), logits.softmax(-1).split(sizes))]
