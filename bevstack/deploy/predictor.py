"""OnnxPredictor: an exported model under onnxruntime with the eager ``predict(batch)`` output."""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from .graph_predictor import GraphPredictor
from .static_hits import check_overflow

__all__ = ['OnnxPredictor', 'open_predictor', 'split_outputs', 'ROW_KEYS']

# per-box outputs (B, K, ...) that keep only their ``valid`` rows; the rest are per sample (B, ...)
ROW_KEYS = ('boxes', 'scores', 'labels', 'attrs', 'trajs', 'traj_scores')


def split_outputs(outputs: Dict[str, torch.Tensor], metas: Optional[Sequence[dict]] = None) -> List[dict]:
    """Fixed-size batched outputs (``decode_tensors`` / the ONNX graph) -> the eager per-sample dicts:
    ``sample_token`` and the contract's keys (docs/architecture.md), boxes cut to their ``valid`` rows."""
    valid = outputs['valid']
    results = []
    for i in range(valid.shape[0]):
        res = dict(sample_token=(metas[i] if metas else {}).get('sample_token'))
        for key, value in outputs.items():
            if key != 'valid':
                res[key] = value[i][valid[i]] if key in ROW_KEYS else value[i]
        results.append(res)
    return results


class OnnxPredictor(GraphPredictor):
    """``model.onnx`` + its ``export.json``; ``predict(batch)`` / ``forward(batch, mode='predict')`` as the
    eager model (drop-in for ``engine.run_inference``). Inputs are checked against export.json first."""

    KIND = 'single_frame'

    def run(self, arrays: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
        """Raw graph outputs (numpy) of the checked inputs."""
        out = self.run_graph(arrays)
        return check_overflow(out, self.manifest.hit_sets, self.path)  # refuses hits outside the baked sets

    def predict_tensors(self, batch: dict) -> Dict[str, torch.Tensor]:
        arrays = {n: batch[n].detach().cpu().float().numpy() for n in self.manifest.inputs}
        return {k: torch.from_numpy(v) for k, v in self.run(arrays).items()}

    def predict(self, batch: dict) -> List[dict]:
        return split_outputs(self.predict_tensors(batch), batch.get('metas'))


def near_tie_perm(reference: Dict[str, torch.Tensor], got: Dict[str, torch.Tensor], score_tol: float = 1e-5,
                  atol: float = 1e-4) -> torch.Tensor:
    """(B, K) the row of ``got`` that each row of ``reference`` takes (``align_near_ties``)."""
    ref_s, got_s = reference['scores'], got['scores']  # (B, K)
    close = (ref_s[..., :, None] - got_s[..., None, :]).abs() <= score_tol
    close &= reference['labels'][..., :, None] == got['labels'][..., None, :]
    close &= ((reference['boxes'][..., :, None, :] - got['boxes'][..., None, :, :]).abs() <= atol).all(-1)
    k = ref_s.shape[-1]
    eye = torch.eye(k, dtype=torch.bool).expand_as(close)
    own = (close & eye).any(-1)  # the row already matches itself
    first = torch.where(close, torch.arange(k).expand_as(close), k).amin(-1)  # first matching row, k: none
    return torch.where(own | (first == k), torch.arange(k).expand_as(own), first)


def take_rows(value: torch.Tensor, perm: torch.Tensor) -> torch.Tensor:
    """(B, K, ...) rows taken in ``perm`` order ((B, K) row indices)."""
    return torch.gather(value, 1, perm.view(*perm.shape, *([1] * (value.dim() - 2))).expand_as(value))


def permute_rows(got: Dict[str, torch.Tensor], perm: torch.Tensor) -> Dict[str, torch.Tensor]:
    """``got``'s per-box outputs with their rows taken in ``perm`` order ((B, K), ``near_tie_perm``)."""
    return {key: take_rows(v, perm) if key in ROW_KEYS + ('valid',) else v for key, v in got.items()}


def align_near_ties(reference: Dict[str, torch.Tensor], got: Dict[str, torch.Tensor], score_tol: float = 1e-5,
                    atol: float = 1e-4):
    """``got``'s per-box rows reordered where top-k ranked two near-equal scores (within ``score_tol``) the
    other way round: row i takes the row j whose score, label and box match reference row i (itself
    when it does). Returns (aligned outputs, rows moved); other rows and outputs are left as they are."""
    perm = near_tie_perm(reference, got, score_tol, atol)
    return permute_rows(got, perm), int((perm != torch.arange(perm.shape[-1])).sum())
