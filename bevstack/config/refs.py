"""References to other config values: ``ref('a.b')`` (the merged value) and ``ref('_base_.a.b')``.

``ref('pc_range')`` is resolved after every file and every ``--cfg-options`` override is merged,
so one override of ``pc_range`` reaches each place that refers to it. ``ref('_base_.x')`` is what
the file's bases hold at ``x`` when that file is merged: it reuses a value the file's own
assignment or ``_delete_=True`` replaces. ``.edit(...)`` changes a copy of the referenced value
(a list's step patched, replaced, or removed with ``None``); ``.insert(step, after=key)`` adds a step.
"""
from __future__ import annotations

import copy
import sys
from typing import Any, List, Optional, Sequence, Tuple

from .errors import ConfigError, closest_hint
from .merge import DELETE_KEY, merge_dicts, strip_delete

__all__ = ['Ref', 'ref', 'BASE_PREFIX', 'lookup', 'resolve_refs', 'substitute_base_refs']

BASE_PREFIX = '_base_.'
INSERT_KEY = '_insert_'  # an edit entry that adds a list step: {INSERT_KEY: dict(step=..., at=key, after=bool)}


class Ref:
    """A dotted path to another config value, with edits applied to a copy of that value."""

    __slots__ = ('path', 'edits', 'origin')

    def __init__(self, path: str, edits: Sequence[dict] = (), origin: Optional[str] = None):
        self.path, self.edits, self.origin = path, tuple(edits), origin

    @property
    def is_base(self) -> bool:
        return self.path.startswith(BASE_PREFIX)

    def edit(self, edits: dict) -> 'Ref':
        """This reference with ``edits`` applied to its value: a dict's keys merge in; for a list,
        each key is a step (an index, or the ``type`` of exactly one step) whose dict merges in, and
        ``None`` removes the step; the keys apply in order, each to the list the earlier ones left."""
        if not isinstance(edits, dict):
            raise ConfigError(f'{self.where()}: .edit() takes a dict, got {type(edits).__name__}')
        return Ref(self.path, self.edits + (edits,), self.origin)

    def insert(self, step: Any, *, before: Any = None, after: Any = None) -> 'Ref':
        """This reference (to a list) with ``step`` added before or after the step ``before`` /
        ``after`` names (an index, or the ``type`` of exactly one step)."""
        if (before is None) == (after is None):
            raise ConfigError(f'{self.where()}: .insert() takes exactly one of before= and after=')
        at = dict(step=step, at=after, after=True) if before is None else dict(step=step, at=before, after=False)
        return Ref(self.path, self.edits + ({INSERT_KEY: at},), self.origin)

    def where(self) -> str:
        return f"{self.origin or '<config>'}: ref({self.path!r})"

    def __repr__(self) -> str:
        return f'ref({self.path!r})' + ''.join(_edit_repr(e) for e in self.edits)

    def __deepcopy__(self, memo) -> 'Ref':
        return Ref(self.path, copy.deepcopy(self.edits, memo), self.origin)


def _edit_repr(edit: dict) -> str:
    if INSERT_KEY in edit:
        at = edit[INSERT_KEY]
        return f".insert({at['step']!r}, {'after' if at['after'] else 'before'}={at['at']!r})"
    return f'.edit({edit!r})'


def ref(path: str) -> Ref:
    """A reference to the config value at dotted ``path`` (``'_base_.'`` first: the bases' value)."""
    parts = path.split('.') if isinstance(path, str) else ['']
    origin = sys._getframe(1).f_globals.get('__file__')
    if not all(parts) or path == BASE_PREFIX[:-1]:
        raise ConfigError(f'{origin or "<config>"}: ref({path!r}) needs a dotted key such as '
                          f"'model.bev_encoder.pc_range'")
    return Ref(path, (), origin)


def lookup(root: Any, parts: Sequence[str], where: str, follow=None) -> Any:
    """The value at ``parts`` under ``root``; ``follow(ref)`` gives a Ref's value on the way."""
    node = root
    for depth, part in enumerate(parts):
        if isinstance(node, Ref) and follow is not None:
            node = follow(node)
        at = '.'.join(parts[:depth]) or '<root>'
        if isinstance(node, dict):
            if part not in node:
                raise ConfigError(f"{where}: no key '{part}' under '{at}' "
                                  f'({closest_hint(part, node)})')
            node = node[part]
        elif isinstance(node, (list, tuple)):
            if not _is_index(part, len(node)):
                raise ConfigError(f"{where}: '{at}' is a list of {len(node)} items; "
                                  f"'{part}' is not an index of it")
            node = node[int(part)]
        else:
            raise ConfigError(f"{where}: '{at}' is a {type(node).__name__}, it has no key '{part}'")
    return node


def _is_index(part: str, n: int) -> bool:
    try:
        return -n <= int(part) < n
    except ValueError:
        return False


def apply_edits(value: Any, edits: Sequence[dict], where: str) -> Any:
    for edit in edits:
        if INSERT_KEY in edit:
            value = _insert_step(value, edit[INSERT_KEY], where)
        elif isinstance(value, (dict, list)) and edit.get(DELETE_KEY):
            value = strip_delete(edit)
        elif isinstance(value, dict):
            value = merge_dicts(value, edit)
        elif isinstance(value, list):
            value = list(value)
            for key, patch in edit.items():
                i = _step_index(value, key, where)
                if patch is None:
                    del value[i]
                else:
                    value[i] = merge_dicts({0: value[i]}, {0: patch})[0]  # a step merges like a key
        else:
            raise ConfigError(f'{where}: .edit() needs a dict or a list, the value is a '
                              f'{type(value).__name__}')
    return value


def _insert_step(value: Any, at: dict, where: str) -> list:
    if not isinstance(value, list):
        raise ConfigError(f'{where}: .insert() needs a list, the value is a {type(value).__name__}')
    i = _step_index(value, at['at'], where) + int(at['after'])
    return value[:i] + [copy.deepcopy(at['step'])] + value[i:]


def _step_index(steps: list, key: Any, where: str) -> int:
    """The index of list item ``key``: an int, or the ``type`` of exactly one dict item."""
    if isinstance(key, int):
        if not -len(steps) <= key < len(steps):
            raise ConfigError(f'{where}: .edit() index {key} is out of range for {len(steps)} items')
        return key
    types = [s.get('type') if isinstance(s, dict) else None for s in steps]
    hits = [i for i, t in enumerate(types) if t == key]
    if len(hits) != 1:
        what = 'no item' if not hits else f'{len(hits)} items (use an index: {hits})'
        raise ConfigError(f"{where}: .edit() key {key!r} matches {what} of type {key!r}; "
                          f"{closest_hint(key, [t for t in types if t])}")
    return hits[0]


class _Resolver:
    """Resolves every late :class:`Ref` of one config tree against that tree."""

    def __init__(self, root: dict):
        self.root = root

    def value(self, obj: Any, stack: Tuple[str, ...] = ()) -> Any:
        if isinstance(obj, Ref):
            return self.target(obj, stack)
        if isinstance(obj, dict):
            return {k: self.value(v, stack) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)):
            return type(obj)(self.value(v, stack) for v in obj)
        return copy.deepcopy(obj)

    def target(self, r: Ref, stack: Tuple[str, ...]) -> Any:
        if r.is_base:
            raise ConfigError(f'{r.where()}: a _base_ reference is resolved where its file is '
                              f'merged; it cannot appear in a file without _base_ or in an override')
        if r.path in stack:
            raise ConfigError(f"{r.where()}: reference cycle {' -> '.join(stack + (r.path,))}")
        inner = stack + (r.path,)
        found = lookup(self.root, r.path.split('.'), r.where(), lambda x: self.target(x, inner))
        return self.value(apply_edits(found, r.edits, r.where()), inner)


def resolve_refs(root: dict) -> dict:
    """A copy of ``root`` with each ``ref(...)`` replaced by the value it names (after its edits)."""
    return _Resolver(root).value(root)


def substitute_base_refs(obj: Any, bases: dict, filename: str) -> Any:
    """A copy of a file's values with each ``ref('_base_.x')`` replaced by its bases' ``x``."""
    if isinstance(obj, Ref) and obj.is_base:
        parts = obj.path[len(BASE_PREFIX):].split('.')
        found = copy.deepcopy(lookup(bases, parts, obj.where()))
        return apply_edits(found, [substitute_base_refs(e, bases, filename) for e in obj.edits],
                           obj.where())
    if isinstance(obj, dict):
        return {k: substitute_base_refs(v, bases, filename) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(substitute_base_refs(v, bases, filename) for v in obj)
    return obj


def materialize(root: dict, r: Ref) -> Any:
    """The raw (unresolved) value a late Ref names, its edits applied: for overrides through it."""
    found = lookup(root, r.path.split('.'), r.where(), lambda x: materialize(root, x))
    return apply_edits(copy.deepcopy(found), r.edits, r.where())


def ref_paths(obj: Any, prefix: str = '') -> List[Tuple[str, str]]:
    """``(key, referenced path)`` for every Ref in ``obj``, to show where values come from."""
    if isinstance(obj, Ref):
        return [(prefix, repr(obj))]
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) \
        if isinstance(obj, (list, tuple)) else ()
    return [p for k, v in items for p in ref_paths(v, f'{prefix}.{k}' if prefix else str(k))]
