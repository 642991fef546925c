"""``--cfg-options key=value``: parsing the values and applying them to a config tree.

A key must exist, except with a ``+`` prefix (``+runner.max_iters=2`` adds it) and for the last
part of a key inside a ``type=`` dict: those are constructor arguments, which the registry checks
against the signature when it builds the dict.
"""
from __future__ import annotations

import ast
import re
from typing import Any, Dict, Iterable, List, Optional

from .errors import ConfigError, closest_hint
from .merge import merge_dicts
from .refs import Ref, materialize

__all__ = ['parse_cfg_options', 'parse_value', 'apply_overrides', 'NEW_KEY_PREFIX']

NEW_KEY_PREFIX = '+'
_WORDS = {'true': True, 'false': False, 'none': None, 'null': None}
_NUMBER_START = re.compile(r'[+-]?\.?\d')


def parse_cfg_options(items: Optional[Iterable[str]]) -> Dict[str, Any]:
    """Parse CLI ``key=value`` pairs (``+key=value`` for a new key) for ``Config.merge_from_dict``."""
    out: Dict[str, Any] = {}
    for item in items or []:
        if '=' not in item:
            raise ConfigError(f"--cfg-options expects key=value, got '{item}'")
        key, value = item.split('=', 1)
        key = key.strip()
        if not key.lstrip(NEW_KEY_PREFIX):
            raise ConfigError(f"--cfg-options has an empty key in '{item}'")
        out[key] = parse_value(value, key)
    return out


def parse_value(text: str, key: str = '<value>') -> Any:
    """Python literal if it parses (``1``, ``0.1``, ``True``, ``None``, ``[1, 2]``), else a string;
    ``[a,b]`` / ``(a,b)`` / ``a,b`` with bare words become lists/tuples of parsed items. Text that
    looks like a literal (brackets, quotes, a leading digit) but does not parse is an error."""
    low = text.strip()
    if low in _WORDS:
        return _WORDS[low]
    try:
        return ast.literal_eval(low)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError) as err:
        reason = f'{type(err).__name__}: {err}'
    if len(low) >= 2 and low[0] + low[-1] in ('[]', '()'):
        items = [parse_value(v, key) for v in _split_top_level(low[1:-1]) if v.strip()]
        return items if low[0] == '[' else tuple(items)
    parts = _split_top_level(low)
    if len(parts) > 1:
        return [parse_value(v, key) for v in parts]
    if low and (low[0] in '[({\'"' or low[-1] in '])}\'"' or _NUMBER_START.match(low)):
        raise ConfigError(f"--cfg-options {key}: {text!r} looks like a Python literal but does not "
                          f"parse ({reason}); fix it, or quote a string: {key}='\"{text}\"'")
    return text


def _split_top_level(text: str) -> List[str]:
    """Split on commas that are not inside brackets."""
    parts, depth, start = [], 0, 0
    for i, char in enumerate(text):
        depth += char in '[('
        depth -= char in '])'
        if char == ',' and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts


def apply_overrides(root: dict, options: Dict[str, Any]) -> None:
    """Set each ``{'a.b.0.c': value}`` in the plain tree ``root``; see the module docstring."""
    for full_key, value in options.items():
        allow_new = full_key.startswith(NEW_KEY_PREFIX)
        parts = full_key.lstrip(NEW_KEY_PREFIX).split('.')
        if not all(parts):
            raise ConfigError(f"--cfg-options {full_key}: the key has an empty part")
        node: Any = root
        for depth in range(len(parts) - 1):
            node = _descend(root, node, parts, depth, allow_new, full_key)
        _assign(root, node, parts, value, allow_new, full_key)


def _own(root: dict, value: Any) -> Any:
    """A reference on the path of an override becomes a copy of what it names, so the override
    changes this place only (other places that refer to the same value keep it)."""
    return materialize(root, value) if isinstance(value, Ref) else value


def _descend(root: dict, node: Any, parts: List[str], depth: int, allow_new: bool,
             full_key: str) -> Any:
    part, here = parts[depth], '.'.join(parts[:depth]) or '<root>'
    if isinstance(node, list):
        key: Any = _index(node, part, full_key)
    elif isinstance(node, dict):
        key = part
        if part not in node:
            if not allow_new:
                raise _missing(full_key, part, here, node)
            node[part] = {}
    else:
        raise ConfigError(f"--cfg-options {full_key}: '{here}' cannot be indexed: it is a "
                          f'{type(node).__name__}')
    node[key] = _own(root, node[key])
    return node[key]


def _assign(root: dict, node: Any, parts: List[str], value: Any, allow_new: bool,
            full_key: str) -> None:
    last, here = parts[-1], '.'.join(parts[:-1]) or '<root>'
    if isinstance(node, list):
        node[_index(node, last, full_key)] = value
    elif isinstance(node, dict):
        if last not in node and not allow_new and 'type' not in node:
            raise _missing(full_key, last, here, node)
        current = _own(root, node.get(last))
        node[last] = merge_dicts(current, value) if isinstance(value, dict) and \
            isinstance(current, dict) else value
    else:
        raise ConfigError(f"--cfg-options {full_key}: '{here}' is a {type(node).__name__}, "
                          f'not a dict or list')


def _missing(full_key: str, part: str, here: str, node: dict) -> ConfigError:
    key = full_key.lstrip(NEW_KEY_PREFIX)
    return ConfigError(f"--cfg-options {full_key}: the config has no key '{part}' under '{here}' "
                       f'({closest_hint(part, node)}). To add a new key on purpose, write '
                       f'{NEW_KEY_PREFIX}{key}=...')


def _index(node: list, part: str, key: str) -> int:
    try:
        idx = int(part)
    except ValueError:
        raise ConfigError(f"--cfg-options {key}: '{part}' indexes a list; use an integer") from None
    if not -len(node) <= idx < len(node):
        raise ConfigError(f'--cfg-options {key}: index {idx} out of range for a list of '
                          f'{len(node)} items')
    return idx
