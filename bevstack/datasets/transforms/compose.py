"""Compose: build a list of transform configs from ``TRANSFORMS`` and run them in order."""
from __future__ import annotations

from typing import Any, Dict, Sequence

from bevstack.registry import TRANSFORMS


class Compose:
    """Run transforms on a results dict in order; each transform takes and returns the dict."""

    def __init__(self, transforms: Sequence[Any] = ()):
        self.transforms = [TRANSFORMS.build(t) if hasattr(t, 'keys') else t for t in transforms]
        for t in self.transforms:
            if not callable(t):
                raise TypeError(f'pipeline entry {t!r} is neither a transform config nor callable')

    def __call__(self, results: Dict[str, Any]) -> Dict[str, Any]:
        for t in self.transforms:
            results = t(results)
        return results

    def __repr__(self) -> str:
        inner = ',\n  '.join(repr(t) for t in self.transforms)
        return f'Compose(\n  {inner})'
