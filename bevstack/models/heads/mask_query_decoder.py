"""Parts of the mask-query BEV decoder: one decoder layer (self-attention -> cross-attention to the
flattened BEV with sine positions -> FFN, post-norms as DETR), the attribute code of a box and the
no-NMS panoptic merge of Mask2Former's inference (`merge_segments_dense`: all queries with a keep mask, in fixed
shapes, what ``predict`` and the ONNX export share; `merge_segments`: that pass in rounds, so duplicates do not
drop each other) and the split of its fixed-size outputs into per-scan
predictions (`split_decoded`, optionally into connected pieces, `mask_pieces`)."""
from __future__ import annotations

from typing import Dict, List, NamedTuple, Optional, Sequence

import torch
from torch import nn

from ..attention.quantify import QuantifyAttention
from .mask_pieces import piece_instances, split_panoptic

N_ATTRS = 8  # log l, log w, log h, x, y, z, sin yaw, cos yaw


def folded_cross_attention(attn: nn.MultiheadAttention, q: torch.Tensor, key: torch.Tensor, value: torch.Tensor):
    """``attn(q, key^T, value^T)`` for a memory laid out channel-first, key / value (B, C, L), q (B, N, C) ->
    (B, N, C). The key and value projections are folded into the few queries instead of applied to the L cells:
    (W_q q) . (W_k k) = (W_k^T W_q q) . k, and sum_j a_j W_v v_j = W_v sum_j a_j v_j since the weights sum to
    one; the key bias adds a constant per query and drops out of the softmax. Same FLOPs as the plain form for
    N x heads ~ C, without the (L, C) projections, their layout copies and a flash kernel built for long queries
    (the tiny config's training step: 0.73-0.76 -> 0.63-0.65 s on 2 AVX2 cores)."""
    b, n, c = q.shape
    h = attn.num_heads
    w_q, w_k, w_v = attn.in_proj_weight.view(3, h, c // h, c).unbind(0)
    b_q, _, b_v = attn.in_proj_bias.view(3, h, c // h).unbind(0)
    q_heads = (torch.einsum('bnc,hdc->bhnd', q, w_q) + b_q[:, None]) * (c // h) ** -0.5
    logits = torch.bmm(torch.einsum('bhnd,hdc->bhnc', q_heads, w_k).reshape(b, h * n, c), key)
    context = torch.bmm(logits.softmax(-1), value.transpose(1, 2)).view(b, h, n, c)
    out = torch.einsum('bhnc,hdc->bnhd', context, w_v) + b_v
    return attn.out_proj(out.reshape(b, n, c))


class MaskDecoderLayer(nn.Module):
    """``self_attn``: 'standard' (multi-head attention over the queries, DETR) or 'quantify' (the project's
    QuantifyAttention, docs/quantify_attention.md: a per-head channel self-correlation of the queries)."""

    SELF_ATTN = ('standard', 'quantify')

    def __init__(self, dim: int, heads: int = 8, ffn_ratio: int = 4, self_attn: str = 'standard'):
        super().__init__()
        if self_attn not in self.SELF_ATTN:
            raise ValueError(f'MaskDecoderLayer: self_attn={self_attn!r}; choose one of {self.SELF_ATTN} '
                             '(model.head.self_attn)')
        self.self_attn_kind = self_attn
        self.self_attn = (nn.MultiheadAttention(dim, heads, batch_first=True) if self_attn == 'standard'
                          else QuantifyAttention(dim, heads, correlation='query'))
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn_ratio * dim), nn.ReLU(inplace=True), nn.Linear(ffn_ratio * dim, dim))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))

    def _self_attention(self, q, query_pos):
        if self.self_attn_kind == 'quantify':
            return self.self_attn(q, query_pos=query_pos)  # Eq. 2: K (the queries + positions) is the content
        k = q + query_pos
        return self.self_attn(k, k, q, need_weights=False)[0]

    def forward(self, q, query_pos, key, value):
        """q, query_pos (B, N, C); key (the BEV + its sine positions) and value (the BEV), (B, C, H x W)."""
        q = self.norms[0](q + self._self_attention(q, query_pos))
        cross = folded_cross_attention(self.cross_attn, q + query_pos, key, value)
        q = self.norms[1](q + cross)
        return self.norms[2](q + self.ffn(q))


def _range(point_cloud_range, device):
    r = torch.as_tensor(point_cloud_range, dtype=torch.float32, device=device)
    return r[:3], r[3:6] - r[:3]


def encode_attrs(boxes: torch.Tensor, point_cloud_range) -> torch.Tensor:
    """(G, >= 7) boxes x, y, z, w, l, h, yaw (metres, LiDAR frame) -> (G, 8) log l, log w, log h, the centre
    normalised to [0, 1] over the BEV range (DETR normalises box centres by the image size), sin, cos."""
    lo, span = _range(point_cloud_range, boxes.device)
    size = boxes[:, 3:6].clamp_min(1e-3).log()
    centre = (boxes[:, :3] - lo) / span
    return torch.cat([size[:, [1, 0, 2]], centre, boxes[:, 6:7].sin(), boxes[:, 6:7].cos()], 1)


def decode_attrs(attrs: torch.Tensor, point_cloud_range) -> torch.Tensor:
    """(K, 8) -> (K, 7) x, y, z, w, l, h, yaw in metres (the inverse of `encode_attrs`)."""
    lo, span = _range(point_cloud_range, attrs.device)
    size = attrs[:, :3].exp()
    return torch.cat([attrs[:, 3:6] * span + lo, size[:, [1, 0, 2]], torch.atan2(attrs[:, 6:7], attrs[:, 7:8])], 1)


def centre_on_footprint(boxes: torch.Tensor, mask_probs: torch.Tensor, point_cloud_range) -> torch.Tensor:
    """boxes (B, Q, 7) with x, y moved to the centroid of each query's mask cells (probability > 0.5; row i along
    +x, column j along +y, cell centres); a query without cells keeps its regressed centre. A query alone regresses
    its centre poorly (1.65 m off on the tiny demo's true positives) while its mask lies on the object (0.29 m)."""
    _, _, h, w = mask_probs.shape
    lo, span = _range(point_cloud_range, mask_probs.device)
    cells = (mask_probs > 0.5).to(mask_probs.dtype)
    area = cells.sum((2, 3))
    x = lo[0] + ((cells.sum(3) * torch.arange(h, device=cells.device)).sum(2) / area.clamp_min(1) + 0.5) * span[0] / h
    y = lo[1] + ((cells.sum(2) * torch.arange(w, device=cells.device)).sum(2) / area.clamp_min(1) + 0.5) * span[1] / w
    xy = torch.where((area > 0)[..., None], torch.stack([x, y], -1), boxes[..., :2])
    return torch.cat([xy, boxes[..., 2:]], -1)


def instance_set(scores: torch.Tensor, labels: torch.Tensor, mask_probs: torch.Tensor) -> dict:
    """The predictions mask AP ranks (Mask2Former's instance inference, per query its best class; no
    foreground threshold and no merge, which would cut the precision-recall curve short): every query with a
    non-empty mask (probability > 0.5) and a score > 0, scored p_class x its mean mask probability inside the
    mask. scores, labels (Q,), mask_probs (Q, H, W) -> inst_masks (M, H, W) bool, inst_labels, inst_scores (M,)."""
    masks = mask_probs > 0.5
    keep = (masks.flatten(1).sum(1) > 0) & (scores > 0)
    return dict(inst_masks=masks[keep], inst_labels=labels[keep], inst_scores=(scores * mask_score(mask_probs))[keep])


def mask_score(mask_probs: torch.Tensor) -> torch.Tensor:
    """(..., H, W) -> (...): the mean probability over a mask's own cells (> 0.5), 0 for an empty one (Mask2Former)."""
    masks = mask_probs > 0.5
    return (mask_probs * masks).flatten(-2).sum(-1) / masks.flatten(-2).sum(-1).clamp_min(1)


def merge_segments(scores: torch.Tensor, keep: torch.Tensor, mask_probs: torch.Tensor, overlap: float = 0.8,
                   rounds: int = 3):
    """`merge_segments_dense` in rounds, so two duplicates that split an object between them do not both lose it.

    One pass drops every query that keeps < `overlap` of its mask at once: two high-scoring queries on one object
    split its cells and both go (on the tiny demo's val rooms 44 of 251 objects had a query of the right class at
    IoU > 0.5 dropped this way). Here, per round, a failing query leaves unless it ranks (score x `mask_score`)
    above every failing query whose mask shares a cell with its own; the argmax is then redone among the rest.
    Every round removes a query or ends; after ``rounds`` (0: Mask2Former's single pass) the last pass decides.
    Eager stops at the fixed point; a trace (the ONNX export) runs every round, with the same result."""
    terms = _merge_terms(scores, mask_probs)
    if rounds <= 0:
        return _merge_pass(terms, keep, overlap)
    fg = terms.fg.float()
    rank = scores * (mask_probs.flatten(2) * fg).sum(2) / terms.area.clamp_min(1)  # `mask_score` on the terms
    order = torch.arange(scores.shape[1], device=scores.device)
    other = order[:, None] != order[None, :]  # not torch.eye: onnxruntime has no boolean EyeLike
    shares = (fg @ fg.transpose(1, 2) > 0) & other  # (B, Q, Q): masks with a common cell
    # (B, Q, Q) [b, i, j]: query j ranks above query i (ties: the lower index)
    ri, rj = rank[:, :, None], rank[:, None, :]
    above = (rj > ri) | ((rj == ri) & (order[None, :] < order[:, None]))
    for _ in range(rounds):
        _, alive = _merge_pass(terms, keep, overlap)
        failing = keep & ~alive
        if not torch.jit.is_tracing() and not bool(failing.any()):
            break
        rivals = shares & failing[:, None, :] & failing[:, :, None]
        stays = failing & rivals.any(2) & ~(rivals & above).any(2)
        keep = keep & ~(failing & ~stays)
    return _merge_pass(terms, keep, overlap)


def merge_segments_dense(scores: torch.Tensor, keep: torch.Tensor, mask_probs: torch.Tensor, overlap: float = 0.8):
    """Mask2Former's merge over the Q queries of a batch, the kept ones chosen by ``keep`` (B, Q) bool:
    each cell -> the kept query of highest score x mask probability (among cells some kept query covers with
    probability > 0.5); a query that keeps < `overlap` of its own mask (> 0.5) loses its cells. scores (B, Q),
    mask_probs (B, Q, H, W) -> the panoptic map (B, H, W) of indices into the surviving queries in query order
    (-1 none) and the survivors (B, Q) bool. A query not kept never wins a cell (its score x probability is -1)."""
    return _merge_pass(_merge_terms(scores, mask_probs), keep, overlap)


class _MergeTerms(NamedTuple):
    """What every pass of the merge reads, whatever is kept, over flattened cells (B, Q, HW)."""
    weighted: torch.Tensor  # score x mask probability
    fg: torch.Tensor  # the masks, probability > 0.5
    area: torch.Tensor  # (B, Q) their cells, float sums: exact below 2^24 cells, faster than a sum over bools
    size: torch.Size  # (H, W)


def _merge_terms(scores: torch.Tensor, mask_probs: torch.Tensor) -> _MergeTerms:
    fg = (mask_probs > 0.5).flatten(2)
    return _MergeTerms(scores[:, :, None] * mask_probs.flatten(2), fg, fg.float().sum(2), mask_probs.shape[-2:])


def _merge_pass(terms: _MergeTerms, keep: torch.Tensor, overlap: float):
    """One pass of `merge_segments_dense` on its terms."""
    best = terms.weighted.masked_fill(~keep[:, :, None], -1.0).argmax(1)  # (B, HW): the first maximum in query order
    fg = terms.fg & keep[:, :, None]
    covered = fg.any(1)  # (B, HW)
    own = terms.area * keep
    # per query the cells it wins (covered) and those of them inside its own mask: scatter-adds over the
    # cells (O(HW), not a (B, Q, H, W) one-hot)
    won = own.new_zeros(own.shape).scatter_add(1, best, covered.float())
    fg_best = torch.gather(fg, 1, best[:, None]).squeeze(1)  # the winner's mask holds the cell
    inside = own.new_zeros(own.shape).scatter_add(1, best, fg_best.float())
    alive = keep & (own > 0) & (won > 0) & (inside >= overlap * own)
    rank = torch.cumsum(alive.long(), 1) - 1  # a survivor's index among the survivors
    seg = torch.gather(rank, 1, best)
    hit = covered & torch.gather(alive, 1, best)
    return torch.where(hit, seg, torch.full_like(seg, -1)).view(-1, *terms.size), alive


def split_decoded(out: Dict[str, torch.Tensor], min_piece_cells: int = 0,
                  point_cloud_range: Optional[Sequence[float]] = None, instances: bool = True) -> List[dict]:
    """`MaskQueryBEVHead.decode` outputs (B, Q, ...), on any device -> per scan on the CPU the kept segments
    (masks (K, H, W) bool, labels, scores, boxes (K, 7), panoptic (H, W): the ``keep`` rows in query order) and,
    with ``instances``, the instance set of mask AP (`instance_set`: every query; an evaluation output, so only
    it moves all Q masks off the device). ``min_piece_cells`` > 0: each segment and each query's mask split into
    its connected pieces of at least that many cells (`mask_pieces`; the boxes re-centred on their piece, which
    needs ``point_cloud_range``), a segment's mask being its cells of the panoptic map."""
    if min_piece_cells and point_cloud_range is None:
        raise ValueError('split_decoded: min_piece_cells needs the point_cloud_range to centre the boxes')
    results = []
    for i in range(len(out['keep'])):
        keep, scores, labels, boxes, panoptic = (out[k][i].cpu() for k in ('keep', 'scores', 'labels', 'boxes',
                                                                            'panoptic'))
        # all Q masks leave the device for the instance set only; the segments need their kept rows at most
        probs = out['mask_probs'][i].cpu() if instances else None
        if not min_piece_cells:
            rows = probs[keep] if instances else out['mask_probs'][i][out['keep'][i]].cpu()
            res = dict(masks=rows > 0.5, labels=labels[keep], scores=scores[keep], boxes=boxes[keep],
                       panoptic=panoptic)
            results.append(dict(res, **instance_set(scores, labels, probs)) if instances else res)
            continue
        kept = torch.nonzero(keep).flatten()
        pan, source = split_panoptic(panoptic, len(kept), min_piece_cells)
        q = kept[source]
        masks = pan[None] == torch.arange(len(q))[:, None, None]
        res = dict(masks=masks, labels=labels[q], scores=scores[q], panoptic=pan,
                   boxes=centre_on_footprint(boxes[q][None], masks[None].float(), point_cloud_range)[0])
        results.append(dict(res, **piece_instances(scores, labels, probs, min_piece_cells)) if instances else res)
    return results
