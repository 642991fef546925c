"""GRUMotionHead: multi-modal future trajectories per detected agent (paper Eq. 4-6).

Per agent, y = concat(F_det, F_map) (Eq. 4): the detection query embedding and the BEV feature
bilinearly sampled at the agent's centre. A cascade of GRU cells, one per future step, each with
its own linear decoder (Eq. 5-6), unrolls K mode-specific hidden states and emits each step's
displacement; positions are their running sum (offsets from the agent's centre, ego frame).
Trained with winner-takes-all displacement + mode classification on Hungarian-matched agents.
``rollout`` (the cascade from any per-agent summary, with a per-step hook), ``wta_loss`` and
``matched_targets`` are public: the temporal motion head reuses them around its own observation GRU.
"""
from __future__ import annotations

from typing import Callable, Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import HEADS
from ..utils.det_common import gather_rows
from .bev_sampling import sample_bev

__all__ = ['GRUMotionHead', 'require_context']

# (step t, GRU input (A*K, D), positions reached so far (A, K, 2)) -> the GRU input of step t
StepHook = Callable[[int, torch.Tensor, torch.Tensor], torch.Tensor]


def require_context(context: Optional[dict], keys: Sequence[str], who: str) -> dict:
    """``context`` when it holds every key (the detection head's outputs), else a KeyError naming them."""
    missing = [key for key in keys if context is None or key not in context]
    if missing:
        raise KeyError(f'{who} needs {missing} from the detection head in `context`; '
                       f"configure heads.det before heads.motion (QuantifyDetHead writes them)")
    return context


@HEADS.register_module()
class GRUMotionHead(nn.Module):
    """Agents' (query, BEV position) -> (A, K, T, 2) trajectories + (A, K) mode logits.

    Needs the detection head's context (``det.queries``, ``det.boxes`` and ``det.assign`` /
    ``det.keep``): the detector runs it after ``det`` (``requires = ('det',)``).
    """

    requires = ('det',)

    def __init__(self, pc_range: Sequence[float], query_dims: int = 256, bev_channels: int = 256,
                 hidden_dims: int = 256, num_modes: int = 6, fut_steps: int = 12,
                 loss_reg_weight: float = 1.0, loss_cls_weight: float = 0.5):
        super().__init__()
        self.pc_range = tuple(float(v) for v in pc_range)
        self.num_modes, self.fut_steps, self.hidden_dims = num_modes, fut_steps, hidden_dims
        self.loss_reg_weight, self.loss_cls_weight = loss_reg_weight, loss_cls_weight
        self.input_proj = nn.Sequential(nn.Linear(query_dims + bev_channels, hidden_dims), nn.LayerNorm(hidden_dims),
                                        nn.ReLU(inplace=True))
        self.init_hidden = nn.Linear(hidden_dims, hidden_dims)
        self.mode_embed = nn.Embedding(num_modes, hidden_dims)
        self.pos_proj = nn.Linear(2, hidden_dims)  # feeds the position reached so far back in
        self.grus = nn.ModuleList(nn.GRUCell(hidden_dims, hidden_dims) for _ in range(fut_steps))
        self.decoders = nn.ModuleList(nn.Linear(hidden_dims, 2) for _ in range(fut_steps))  # Eq. (6)
        self.mode_cls = nn.Sequential(nn.Linear(hidden_dims, hidden_dims), nn.ReLU(inplace=True),
                                      nn.Linear(hidden_dims, 1))

    @property
    def bev_range(self) -> Tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the BEV grid, metres."""
        r = self.pc_range
        return (r[0], r[1], r[3], r[4])

    # ------------------------------------------------------------------ forward
    def agent_features(self, bev: torch.Tensor, queries: List[torch.Tensor],
                       centers: List[torch.Tensor]) -> torch.Tensor:
        """Eq. (4): per-sample queries (A_b, Cq) and centres (A_b, 2) -> y (sum A_b, Cq + C_bev)."""
        f_map = [sample_bev(bev[i:i + 1], c[None].detach(), self.bev_range)[0]
                 for i, c in enumerate(centers)]  # loop over the B samples only
        return torch.cat([torch.cat(queries), torch.cat(f_map)], dim=-1)

    def forward(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """y (A, Cq + C_bev) -> trajectories (A, K, T, 2) (cumulative offsets) and mode logits (A, K)."""
        return self.rollout(self.input_proj(y))

    def rollout(self, x: torch.Tensor, step_hook: Optional[StepHook] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """The cascade of Eq. (5)-(6) from a summary per agent x (A, D), or one per agent and mode
        (A, K, D) -> trajectories (A, K, T, 2) and mode logits (A, K).  ``step_hook(t, inp, pos)``
        may change each step's GRU input (A*K, D), given the positions reached so far (A, K, 2)."""
        a, k, d = x.shape[0], self.num_modes, self.hidden_dims  # explicit: a = 0 has no -1 to infer
        if x.dim() == 2:
            h = torch.tanh(self.init_hidden(x))[:, None] + self.mode_embed.weight[None]  # (A, K, D)
            x = x[:, None].expand(-1, k, -1)
        else:
            h = torch.tanh(self.init_hidden(x)) + self.mode_embed.weight[None]
        h, x = h.reshape(a * k, d), x.reshape(a * k, d)
        pos = x.new_zeros(a * k, 2)
        steps = []
        for t in range(self.fut_steps):  # one GRU cell per future step
            inp = x + self.pos_proj(pos)
            if step_hook is not None:
                inp = step_hook(t, inp, pos.view(a, k, 2))
            h = self.grus[t](inp, h)
            pos = pos + self.decoders[t](h)  # Eq. (6): the step's displacement
            steps.append(pos)
        return torch.stack(steps, 1).view(a, k, self.fut_steps, 2), self.mode_cls(h).view(a, k)

    # --------------------------------------------------------------------- loss
    def matched_targets(self, batch: dict, assign) -> Tuple[torch.Tensor, torch.Tensor]:
        """The matched GTs' future (A, T, 2) and its mask (A, T) over the samples' ``assign`` pairs."""
        for key in ('gt_traj', 'gt_traj_mask'):
            if key not in batch:
                raise KeyError(f"{type(self).__name__}.loss: batch has no '{key}' (keys: {sorted(batch)})")
        gt = torch.cat([batch['gt_traj'][i][g] for i, (_, g) in enumerate(assign)])  # (A, T, 2)
        mask = torch.cat([batch['gt_traj_mask'][i][g] for i, (_, g) in enumerate(assign)]).to(gt.dtype)
        if gt.shape[1] != self.fut_steps:
            raise ValueError(f'GRUMotionHead: gt_traj has {gt.shape[1]} future steps, the head predicts '
                             f'{self.fut_steps}; set heads.motion.fut_steps to match the dataset')
        return gt, mask

    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Winner-takes-all L1 on the best mode (by masked ADE) + cross-entropy towards that mode."""
        ctx = require_context(context, ('det.queries', 'det.boxes', 'det.assign'), 'GRUMotionHead')
        assign = ctx['det.assign']
        gt, mask = self.matched_targets(batch, assign)
        queries = [ctx['det.queries'][i, p] for i, (p, _) in enumerate(assign)]
        centers = [ctx['det.boxes'][i, p, :2] for i, (p, _) in enumerate(assign)]
        trajs, mode_logits = self(self.agent_features(bev, queries, centers))
        return self.wta_loss(trajs, mode_logits, gt, mask)

    def wta_loss(self, trajs: torch.Tensor, mode_logits: torch.Tensor, gt: torch.Tensor,
                 mask: torch.Tensor) -> Dict[str, torch.Tensor]:
        """Winner-takes-all over the K modes: trajs (A, K, T, 2), logits (A, K), gt (A, T, 2), mask (A, T)
        -> ``loss_reg`` (L1 of the best mode by masked ADE) and ``loss_cls`` (cross-entropy towards it)."""
        mask = mask * torch.isfinite(gt).all(-1).to(mask.dtype)  # a NaN step is an unknown step
        gt = torch.nan_to_num(gt)
        valid = mask.sum(-1) > 0  # agents with at least one known future step
        if not valid.any():
            zero = trajs.sum() * 0.0 + mode_logits.sum() * 0.0  # keeps every parameter in the graph
            return dict(loss_reg=zero, loss_cls=zero.clone())
        trajs, mode_logits, gt, mask = trajs[valid], mode_logits[valid], gt[valid], mask[valid]
        dist = (trajs - gt[:, None]).norm(dim=-1)  # (A, K, T)
        ade = (dist * mask[:, None]).sum(-1) / mask.sum(-1, keepdim=True)  # (A, K)
        best = ade.detach().argmin(-1)  # (A,)
        best_traj = trajs[torch.arange(trajs.shape[0], device=trajs.device), best]  # (A, T, 2)
        l1 = ((best_traj - gt).abs().sum(-1) * mask).sum() / mask.sum()
        return dict(loss_reg=self.loss_reg_weight * l1,
                    loss_cls=self.loss_cls_weight * F.cross_entropy(mode_logits, best))

    # ------------------------------------------------------------------ predict
    @torch.no_grad()
    def predict(self, bev: torch.Tensor, batch: Optional[dict] = None,
                context: Optional[dict] = None) -> List[Dict[str, torch.Tensor]]:
        """Per sample ``trajs`` (K, n_modes, T, 2) and ``traj_scores`` (K, n_modes) of the kept boxes."""
        ctx = require_context(context, ('det.queries', 'det.boxes', 'det.keep'), 'GRUMotionHead')
        keep = ctx['det.keep']
        queries = [ctx['det.queries'][i, q] for i, q in enumerate(keep)]
        centers = [ctx['det.boxes'][i, q, :2] for i, q in enumerate(keep)]
        trajs, logits = self(self.agent_features(bev, queries, centers))
        probs = logits.softmax(-1)
        sizes = [q.numel() for q in keep]
        return [dict(trajs=t.float(), traj_scores=s.float())
                for t, s in zip(trajs.split(sizes), probs.split(sizes))]

    def decode(self, bev: torch.Tensor, batch: Optional[dict] = None,
               context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Fixed size, tensors only (the exported graph's outputs): ``trajs`` (B, K, n_modes, T, 2) and
        ``traj_scores`` (B, K, n_modes) of every decoded box (``det.index``, (B, K)), valid or not."""
        ctx = require_context(context, ('det.queries', 'det.boxes', 'det.index'), 'GRUMotionHead')
        index = ctx['det.index']
        centers = gather_rows(ctx['det.boxes'], index)[..., :2]  # (B, K, 2)
        y = torch.cat([gather_rows(ctx['det.queries'], index), sample_bev(bev, centers, self.bev_range)], -1)
        trajs, logits = self(y.flatten(0, 1))
        b, k = index.shape
        return dict(trajs=trajs.view(b, k, *trajs.shape[1:]).float(),
                    traj_scores=logits.softmax(-1).view(b, k, -1).float())
