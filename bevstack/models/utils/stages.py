"""The check every multi-stage backbone shares: which of its stages it returns."""
from __future__ import annotations

from typing import Sequence, Tuple

__all__ = ['check_out_indices']


def check_out_indices(owner: str, out_indices: Sequence[int], num_stages: int = 4) -> Tuple[int, ...]:
    """``out_indices`` as a tuple, or a ValueError naming ``owner`` when it is empty or out of range."""
    if not out_indices or any(i not in range(num_stages) for i in out_indices):
        raise ValueError(f'{owner}: out_indices must be a non-empty subset of 0..{num_stages - 1}, '
                         f'got {out_indices}')
    return tuple(out_indices)
