"""Streaming parity with the tracker in between: rows whose tracker decision differs are compared apart.

The tracker (``HistoryVelocity``) between the two streaming graphs picks, per box, discrete things: the
winning velocity hypothesis, the runner-up (``velocity_alternatives``, the prior of a held-still box's
motion modes), the past box each frame matches (``track_past``). Each pick compares floats (support
residuals, distances to ``support_radius``), so two inputs that differ by the float noise of another
runtime (1e-5 m) can pick differently where two candidates are within that noise of each other: a
near tie. The forecast of such a row then differs by the velocity gap times the horizon (1 m/s over
6 s: 6 m), which is not a deployment error. ``TrackerRecorder`` keeps both sides' tracker outputs;
``decision_flips`` marks the rows where they differ beyond ``atol`` (a different pick; the same pick
differs by ~1e-5); the parity of the forecasts is taken over the other rows, and the flips are counted.
"""
from __future__ import annotations

from typing import Dict, List, Optional

import torch
import torch.nn as nn

from ..models.temporal.stream_tracking import TRACK_KEYS
from .predictor import take_rows

__all__ = ['TrackerRecorder', 'decision_flips', 'any_flip', 'FORECAST_KEYS']

FORECAST_KEYS = ('trajs', 'traj_scores')  # the outputs of the heads after the tracker


class TrackerRecorder:
    """Records every result dict a tracker returns (a forward hook); ``take()`` the ones since the last."""

    def __init__(self, tracker: Optional[nn.Module]):
        self.results: List[dict] = []
        self.handle = tracker.register_forward_hook(self._hook) if tracker is not None else None

    def _hook(self, module, args, out) -> None:
        keys = ('boxes',) + TRACK_KEYS
        self.results.extend({k: r[k].detach().clone() for k in keys if k in r} for r in out)

    def take(self) -> List[dict]:
        out, self.results = self.results, []
        return out

    def close(self) -> None:
        if self.handle is not None:
            self.handle.remove()


def _rows(results: List[dict], valid: torch.Tensor) -> Dict[str, torch.Tensor]:
    """Per-sample tracker results of the valid rows -> (B, K, ...) (zeros on the other rows)."""
    out = {}
    for key in results[0]:
        first = results[0][key]
        full = first.new_zeros(*valid.shape, *first.shape[1:])
        for i, res in enumerate(results):  # over the B samples
            full[i][valid[i]] = res[key].to(full)
        out[key] = full
    return out


def decision_flips(eager: List[dict], ort: List[dict], eager_valid: torch.Tensor, ort_valid: torch.Tensor,
                   perm: torch.Tensor, atol: float = 1e-3) -> Dict[str, torch.Tensor]:
    """Per tracker output, (B, K) bool: the eager rows whose output differs from the ORT row matched to
    them (``perm``: ``predictor.near_tie_perm``) by more than ``atol``: ``velocity``, and where the
    tracker keeps them ``track_past`` / ``velocity_alternatives`` (a masked value or a mask element).
    ``any_flip`` of the result marks the rows whose decision differs."""
    ref, got = _rows(eager, eager_valid), _rows(ort, ort_valid)
    got = {k: take_rows(v, perm) for k, v in got.items()}
    flips = {'velocity': ((ref['boxes'][..., 7:9] - got['boxes'][..., 7:9]).abs().amax(-1) > atol) & eager_valid}
    for value, mask in (('track_past', 'track_past_mask'), ('velocity_alternatives', 'velocity_alternatives_mask')):
        if value not in ref:
            continue
        both = ref[mask] & got[mask]
        differ = (ref[mask] != got[mask]).any(-1) | (((ref[value] - got[value]).abs().amax(-1) > atol) & both).any(-1)
        flips[value] = differ & eager_valid
    return flips


def any_flip(flips: Dict[str, torch.Tensor]) -> torch.Tensor:
    """(B, K) bool: rows where any tracker output of ``decision_flips`` differs."""
    return torch.stack(list(flips.values())).any(0)
