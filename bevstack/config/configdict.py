"""The config tree: :class:`ConfigDict` (attribute access, dotted node paths) and :class:`Config`.

A :class:`Config` keeps the merged tree with its ``ref(...)`` values (``raw``) next to the resolved
values it shows, so an override of a referenced key reaches every place that refers to it.
"""
from __future__ import annotations

import ast
import copy
import os
import pprint
from typing import Any, Dict, Optional

from .errors import ConfigError
from .loading import import_custom_modules, load_with_bases
from .overrides import apply_overrides
from .refs import ref_paths, resolve_refs

__all__ = ['Config', 'ConfigDict']

RESERVED = {'filename', 'text', 'pretty_text', 'dump', 'merge_from_dict', 'fromfile', 'to_dict',
            'copy', 'cfg_path', 'raw', 'references'}


class ConfigDict(dict):
    """A dict with attribute access whose nodes remember their dotted path (``cfg_path``)."""

    cfg_path: Optional[str] = None

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"config node '{self.cfg_path or '<root>'}' has no key "
                                 f"'{name}'; keys: {sorted(self)}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        if name == 'cfg_path':
            object.__setattr__(self, name, value)
        else:
            self[name] = _to_config_dict(value, _join(self.cfg_path, name))

    def __delattr__(self, name: str) -> None:
        del self[name]

    def __deepcopy__(self, memo):
        return _to_config_dict(copy.deepcopy(dict(self), memo), self.cfg_path)

    def copy(self) -> 'ConfigDict':
        return copy.deepcopy(self)

    def to_dict(self) -> dict:
        """Plain nested dicts/lists (no ConfigDict), e.g. to dump or to compare."""
        return _to_plain(self)


def _join(prefix: Optional[str], key: Any) -> str:
    return f'{prefix}.{key}' if prefix else str(key)


def _to_config_dict(obj: Any, path: Optional[str] = None) -> Any:
    """Convert nested dicts to ConfigDict (setting each node's path), recursing into lists."""
    if isinstance(obj, dict):
        node = ConfigDict()
        node.cfg_path = path
        for k, v in obj.items():
            dict.__setitem__(node, k, _to_config_dict(v, _join(path, k)))
        return node
    if isinstance(obj, (list, tuple)):
        items = [_to_config_dict(v, _join(path, i)) for i, v in enumerate(obj)]
        return type(obj)(items) if isinstance(obj, list) else tuple(items)
    return obj


def _to_plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_to_plain(v) for v in obj)
    return obj


class Config(ConfigDict):
    """The merged config of a file: a :class:`ConfigDict` that knows its ``filename``."""

    filename: Optional[str] = None

    def __init__(self, cfg_dict: Optional[dict] = None, filename: Optional[str] = None):
        super().__init__()
        object.__setattr__(self, 'filename', filename)
        self._set_raw(_to_plain(cfg_dict or {}))

    def _set_raw(self, raw: dict) -> None:
        """Resolve ``raw``'s references and show the result; keep both (see :meth:`raw`)."""
        resolved = resolve_refs(raw)
        object.__setattr__(self, '_raw', raw)
        object.__setattr__(self, '_resolved', resolved)
        dict.clear(self)
        for k, v in resolved.items():
            dict.__setitem__(self, k, _to_config_dict(v, str(k)))

    def raw(self) -> dict:
        """The merged tree with its ``ref(...)`` values. After a direct edit (``cfg.a.b = v``) it
        is the edited, resolved tree: the edit wins and later overrides start from it."""
        plain = self.to_dict()
        return self._raw if plain == self._resolved else plain

    def references(self) -> list:
        """``(key, 'ref(...)')`` for every reference of the merged tree, in file order."""
        return ref_paths(self.raw())

    def __setattr__(self, name: str, value: Any) -> None:
        if name == 'filename':
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def __deepcopy__(self, memo):
        return Config(copy.deepcopy(self.raw(), memo), self.filename)

    @staticmethod
    def fromfile(filename: str, import_custom: bool = True) -> 'Config':
        """Load ``filename`` with its ``_base_`` chain; import ``custom_imports`` modules."""
        cfg = Config(load_with_bases(filename), os.path.abspath(filename))
        for key in cfg:
            if key in RESERVED:
                raise ConfigError(f"{filename}: top-level key '{key}' is reserved; rename it")
        if import_custom and 'custom_imports' in cfg:
            import_custom_modules(cfg['custom_imports'], filename)
        return cfg

    def merge_from_dict(self, options: Dict[str, Any]) -> None:
        """Apply ``{'a.b.0.c': value}`` overrides (``'+a.b'`` adds a new key), then resolve the
        references again, so every place that refers to an overridden key sees the new value."""
        raw = copy.deepcopy(self.raw())
        apply_overrides(raw, options)
        self._set_raw(raw)

    # --------------------------------------------------------------- output
    @property
    def pretty_text(self) -> str:
        """The config as Python source, one top-level assignment per key."""
        lines = []
        for key, value in self.to_dict().items():
            text = pprint.pformat(value, indent=1, width=100, sort_dicts=False)
            lines.append(f'{key} = {text}')
        return '\n'.join(lines) + '\n'

    def dump(self, path: str) -> None:
        """Write a Python config file that :meth:`fromfile` reloads to an equal config."""
        text = self.pretty_text
        try:
            ast.literal_eval('{' + ','.join(f'{k!r}: {pprint.pformat(v)}'
                                             for k, v in self.to_dict().items()) + '}')
        except (ValueError, SyntaxError) as err:
            raise ConfigError(f'config {self.filename} holds values that are not Python '
                              f'literals and cannot be dumped: {err}') from None
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = f'{path}.tmp'
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(f'# merged config dumped by bevstack from {self.filename}\n{text}')
        os.replace(tmp, path)

    def __repr__(self) -> str:
        return f'Config(filename={self.filename!r}):\n{self.pretty_text}'


