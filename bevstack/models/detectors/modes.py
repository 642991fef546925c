"""The ``forward(batch, mode)`` dispatch every detector shares (mmdet3d's ``loss`` / ``predict`` / ``tensor``)."""
from __future__ import annotations

__all__ = ['run_mode']

MODES = {'loss': 'loss', 'predict': 'predict', 'tensor': 'forward_tensor'}


def run_mode(model, batch: dict, mode: str):
    """``model.loss(batch)``, ``model.predict(batch)`` or ``model.forward_tensor(batch)`` by ``mode``;
    a mode the model lacks names the ones it has."""
    method = getattr(model, MODES[mode], None) if mode in MODES else None
    if method is None:
        have = [m for m, name in MODES.items() if hasattr(model, name)]
        raise ValueError(f'{type(model).__name__}.forward: mode must be one of {have}, got {mode!r}')
    return method(batch)
