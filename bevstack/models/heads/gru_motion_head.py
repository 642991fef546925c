"""GRUMotionHead: multi-modal future trajectories per detected agent (paper Eq. 4-6).

Per agent, y = concat(F_det, F_map) (Eq. 4): the detection query embedding and the BEV feature
bilinearly sampled at the agent's centre. A cascade of GRU cells, one per future step, each with
its own linear decoder (Eq. 5-6), unrolls K mode-specific hidden states and emits each step's
displacement; positions are their running sum (offsets from the agent's centre, ego frame).
Trained with winner-takes-all displacement + mode classification on Hungarian-matched agents.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import torch
import torch.nn as nn
import torch.nn.functional as F

from ...registry import HEADS
from ..utils.det_common import gather_rows
from .bev_sampling import sample_bev

__all__ = ['GRUMotionHead']


@HEADS.register_module()
class GRUMotionHead(nn.Module):
    """Agents' (query, BEV position) -> (A, K, T, 2) trajectories + (A, K) mode logits.

    Needs the detection head's context (``det.queries``, ``det.boxes`` and ``det.assign`` /
    ``det.keep``): the detector runs it after ``det`` (``requires = ('det',)``).
    """

    requires = ('det',)

    def __init__(self, pc_range: Sequence[float], query_dims: int = 256, bev_channels: int = 256,
                 hidden_dims: int = 256, num_modes: int = 6, fut_steps: int = 12,
                 share_gru: bool = False, loss_reg_weight: float = 1.0, loss_cls_weight: float = 0.5):
        super().__init__()
        self.pc_range = tuple(float(v) for v in pc_range)
        self.num_modes, self.fut_steps, self.hidden_dims = num_modes, fut_steps, hidden_dims
        self.loss_reg_weight, self.loss_cls_weight = loss_reg_weight, loss_cls_weight
        self.input_proj = nn.Sequential(nn.Linear(query_dims + bev_channels, hidden_dims), nn.LayerNorm(hidden_dims),
                                        nn.ReLU(inplace=True))
        self.init_hidden = nn.Linear(hidden_dims, hidden_dims)
        self.mode_embed = nn.Embedding(num_modes, hidden_dims)
        self.pos_proj = nn.Linear(2, hidden_dims)  # feeds the position reached so far back in
        n_cells = 1 if share_gru else fut_steps
        self.grus = nn.ModuleList(nn.GRUCell(hidden_dims, hidden_dims) for _ in range(n_cells))
        self.decoders = nn.ModuleList(nn.Linear(hidden_dims, 2) for _ in range(fut_steps))  # Eq. (6)
        self.mode_cls = nn.Sequential(nn.Linear(hidden_dims, hidden_dims), nn.ReLU(inplace=True),
                                      nn.Linear(hidden_dims, 1))

    # ------------------------------------------------------------------ forward
    def agent_features(self, bev: torch.Tensor, queries: List[torch.Tensor],
                       centers: List[torch.Tensor]) -> torch.Tensor:
        """Eq. (4): per-sample queries (A_b, Cq) and centres (A_b, 2) -> y (sum A_b, Cq + C_bev)."""
        f_map = [sample_bev(bev[i:i + 1], c[None].detach(), self._bev_range())[0]
                 for i, c in enumerate(centers)]  # loop over the B samples only
        return torch.cat([torch.cat(queries), torch.cat(f_map)], dim=-1)

    def _bev_range(self) -> Tuple[float, float, float, float]:
        r = self.pc_range
        return (r[0], r[1], r[3], r[4])

    def forward(self, y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """y (A, Cq + C_bev) -> trajectories (A, K, T, 2) (cumulative offsets) and mode logits (A, K)."""
        a, k = y.shape[0], self.num_modes
        x = self.input_proj(y)  # (A, D)
        h = torch.tanh(self.init_hidden(x))[:, None] + self.mode_embed.weight[None]  # (A, K, D)
        h = h.reshape(a * k, self.hidden_dims)
        x = x[:, None].expand(-1, k, -1).reshape(a * k, self.hidden_dims)
        pos = y.new_zeros(a * k, 2)
        steps = []
        for t in range(self.fut_steps):  # the cascade of Eq. (5): one GRU cell per future step
            gru = self.grus[min(t, len(self.grus) - 1)]
            h = gru(x + self.pos_proj(pos), h)
            pos = pos + self.decoders[t](h)  # Eq. (6): the step's displacement
            steps.append(pos)
        trajs = torch.stack(steps, 1).view(a, k, self.fut_steps, 2)
        mode_logits = self.mode_cls(h).view(a, k)
        return trajs, mode_logits

    # --------------------------------------------------------------------- loss
    def _need(self, context: Optional[dict], keys: Sequence[str]) -> dict:
        missing = [key for key in keys if context is None or key not in context]
        if missing:
            raise KeyError(f'GRUMotionHead needs {missing} from the detection head in `context`; '
                           f"configure heads.det before heads.motion (QuantifyDetHead writes them)")
        return context

    def loss(self, bev: torch.Tensor, batch: dict, context: Optional[dict] = None) -> Dict[str, torch.Tensor]:
        """Winner-takes-all L1 on the best mode (by masked ADE) + cross-entropy towards that mode."""
        ctx = self._need(context, ('det.queries', 'det.boxes', 'det.assign'))
        for key in ('gt_traj', 'gt_traj_mask'):
            if key not in batch:
                raise KeyError(f"GRUMotionHead.loss: batch has no '{key}' (keys: {sorted(batch)})")
        assign = ctx['det.assign']
        queries = [ctx['det.queries'][i, p] for i, (p, _) in enumerate(assign)]
        centers = [ctx['det.boxes'][i, p, :2] for i, (p, _) in enumerate(assign)]
        gt = torch.cat([batch['gt_traj'][i][g] for i, (_, g) in enumerate(assign)])  # (A, T, 2)
        mask = torch.cat([batch['gt_traj_mask'][i][g] for i, (_, g) in enumerate(assign)]).to(gt.dtype)
        if gt.shape[1] != self.fut_steps:
            raise ValueError(f'GRUMotionHead: gt_traj has {gt.shape[1]} future steps, the head predicts '
                             f'{self.fut_steps}; set heads.motion.fut_steps to match the dataset')
        trajs, mode_logits = self(self.agent_features(bev, queries, centers))
        return self._wta_losses(trajs, mode_logits, gt, mask)

    def _wta_losses(self, trajs, mode_logits, gt, mask) -> Dict[str, torch.Tensor]:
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
        ctx = self._need(context, ('det.queries', 'det.boxes', 'det.keep'))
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
        ctx = self._need(context, ('det.queries', 'det.boxes', 'det.index'))
        index = ctx['det.index']
        centers = gather_rows(ctx['det.boxes'], index)[..., :2]  # (B, K, 2)
        y = torch.cat([gather_rows(ctx['det.queries'], index), sample_bev(bev, centers, self._bev_range())], -1)
        trajs, logits = self(y.flatten(0, 1))
        b, k = index.shape
        return dict(trajs=trajs.view(b, k, *trajs.shape[1:]).float(),
                    traj_scores=logits.softmax(-1).view(b, k, -1).float())
