"""Merging a child config into its bases (``_delete_``) and the check of keys no base defines."""
from __future__ import annotations

import copy
import warnings
from typing import Any, Iterator, Tuple

from .errors import ConfigWarning, closest_hint

__all__ = ['DELETE_KEY', 'merge_dicts', 'strip_delete', 'new_keys', 'warn_new_keys']

DELETE_KEY = '_delete_'


def merge_dicts(base: dict, child: dict) -> dict:
    """Recursively merge ``child`` into a copy of ``base``; ``_delete_=True`` replaces a dict."""
    out = copy.deepcopy(dict(base))
    for key, value in child.items():
        if isinstance(value, dict):
            value = dict(value)
            delete = value.pop(DELETE_KEY, False)
            if not delete and isinstance(out.get(key), dict):
                out[key] = merge_dicts(out[key], value)
            else:
                out[key] = strip_delete(value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def strip_delete(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: strip_delete(v) for k, v in obj.items() if k != DELETE_KEY}
    if isinstance(obj, (list, tuple)):
        return type(obj)(strip_delete(v) for v in obj)
    return obj


def new_keys(base: dict, child: dict, prefix: str = '') -> Iterator[Tuple[str, list]]:
    """``(dotted key, keys the base has there)`` for each key of ``child`` that ``base`` lacks.

    Not checked: dicts under ``_delete_=True`` (they replace), values the base does not hold as a
    dict, and dicts with a ``type`` (their keys are constructor arguments, which the registry checks
    against the signature when it builds them; bases leave most arguments at their defaults).
    """
    if child.get(DELETE_KEY) or 'type' in child or 'type' in base:
        return
    for key, value in child.items():
        if key == DELETE_KEY:
            continue
        path = f'{prefix}{key}'
        if key not in base:
            yield path, list(base)
        elif isinstance(value, dict) and isinstance(base[key], dict):
            yield from new_keys(base[key], value, path + '.')


def warn_new_keys(base: dict, child: dict, filename: str) -> None:
    """Warn once per key that ``filename`` sets and none of its bases defines."""
    for path, there in new_keys(base, child):
        last = path.rsplit('.', 1)[-1]
        warnings.warn(f"{filename}: sets '{path}', which none of its _base_ files defines "
                      f'({closest_hint(last, there)}); a typo? If the key is new on purpose, '
                      f'ignore this warning', ConfigWarning, stacklevel=2)
