"""Python config files with ``_base_`` inheritance, ``_delete_``, ``--cfg-options`` and ``dump``.

A config is a ``.py`` file; its top-level names (not modules, functions or ``_private``
names) become the config.  Config files are *executed*: only load files you trust.
"""
from __future__ import annotations

import ast
import copy
import importlib
import os
import pprint
import sys
import warnings
from typing import Any, Dict, Iterable, List, Optional, Sequence

__all__ = ['Config', 'ConfigDict', 'ConfigError', 'parse_cfg_options', 'import_custom_modules']

BASE_KEY = '_base_'
DELETE_KEY = '_delete_'
RESERVED = {'filename', 'text', 'pretty_text', 'dump', 'merge_from_dict', 'fromfile', 'to_dict',
            'copy', 'cfg_path'}


class ConfigError(Exception):
    """A config file or override could not be read; the message names the file or key."""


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
                out[key] = _strip_delete(value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _strip_delete(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _strip_delete(v) for k, v in obj.items() if k != DELETE_KEY}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_strip_delete(v) for v in obj)
    return obj


def _exec_file(filename: str) -> Dict[str, Any]:
    """Execute one config file and return its public top-level names (with ``_base_``)."""
    with open(filename, encoding='utf-8') as f:
        source = f.read()
    try:
        code = compile(source, filename, 'exec')
    except SyntaxError as err:
        raise ConfigError(f'syntax error in config file {err.filename}, line {err.lineno}: '
                          f'{err.msg}\n    {(err.text or "").rstrip()}') from None
    namespace: Dict[str, Any] = {'__file__': filename, '__name__': '__bevstack_config__'}
    try:
        exec(code, namespace)  # noqa: S102 - config files are trusted code (docs/configs.md)
    except Exception as err:
        tb = err.__traceback__
        line = None
        while tb is not None:
            if tb.tb_frame.f_code.co_filename == filename:
                line = tb.tb_lineno
            tb = tb.tb_next
        raise ConfigError(f'error while executing config file {filename}'
                          f'{f", line {line}" if line else ""}: {type(err).__name__}: {err}') from err
    return {k: v for k, v in namespace.items()
            if (k == BASE_KEY or not k.startswith('_'))
            and not callable(v) and not isinstance(v, type(sys))}


def _load_with_bases(filename: str, chain: Sequence[str]) -> Dict[str, Any]:
    filename = os.path.abspath(os.path.expanduser(filename))
    if filename in chain:
        cycle = ' -> '.join(list(chain[chain.index(filename):]) + [filename])
        raise ConfigError(f'_base_ cycle in configs: {cycle}')
    if not os.path.isfile(filename):
        via = f' (included via {" -> ".join(chain)})' if chain else ''
        raise ConfigError(f'config file not found: {filename}{via}')
    if not filename.endswith('.py'):
        raise ConfigError(f'config files must be Python (.py): {filename}')
    raw = _exec_file(filename)
    bases = raw.pop(BASE_KEY, [])
    if isinstance(bases, str):
        bases = [bases]
    if not isinstance(bases, (list, tuple)) or not all(isinstance(b, str) for b in bases):
        raise ConfigError(f'{filename}: _base_ must be a path or a list of paths, got {bases!r}')
    merged: Dict[str, Any] = {}
    for base in bases:
        base_path = os.path.join(os.path.dirname(filename), base)
        merged = merge_dicts(merged, _load_with_bases(base_path, list(chain) + [filename]))
    return merge_dicts(merged, raw)


class Config(ConfigDict):
    """The merged config of a file: a :class:`ConfigDict` that knows its ``filename``."""

    filename: Optional[str] = None

    def __init__(self, cfg_dict: Optional[dict] = None, filename: Optional[str] = None):
        super().__init__()
        object.__setattr__(self, 'filename', filename)
        for k, v in (cfg_dict or {}).items():
            dict.__setitem__(self, k, _to_config_dict(v, str(k)))

    def __setattr__(self, name: str, value: Any) -> None:
        if name == 'filename':
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def __deepcopy__(self, memo):
        return Config(copy.deepcopy(dict(self), memo), self.filename)

    @staticmethod
    def fromfile(filename: str, import_custom: bool = True) -> 'Config':
        """Load ``filename`` with its ``_base_`` chain; import ``custom_imports`` modules."""
        cfg = Config(_load_with_bases(filename, []), os.path.abspath(filename))
        for key in cfg:
            if key in RESERVED:
                raise ConfigError(f"{filename}: top-level key '{key}' is reserved; rename it")
        if import_custom and 'custom_imports' in cfg:
            import_custom_modules(cfg['custom_imports'], filename)
        return cfg

    # ------------------------------------------------------------ overrides
    def merge_from_dict(self, options: Dict[str, Any]) -> None:
        """Apply ``{'a.b.0.c': value}`` overrides; list indices are integers in the key."""
        for full_key, value in options.items():
            parts = full_key.split('.')
            node: Any = self
            for depth, part in enumerate(parts[:-1]):
                node = _child(node, part, parts[:depth + 1], create=True)
            last = parts[-1]
            if isinstance(node, list):
                idx = _index(node, last, full_key)
                node[idx] = value
            elif isinstance(node, dict):
                if isinstance(value, dict) and isinstance(node.get(last), dict):
                    value = merge_dicts(node[last], value)
                dict.__setitem__(node, last, value)
            else:
                raise ConfigError(f"--cfg-options {full_key}: '{'.'.join(parts[:-1])}' is a "
                                  f'{type(node).__name__}, not a dict or list')
        for k in list(self):  # refresh node types and paths
            dict.__setitem__(self, k, _to_config_dict(_to_plain(self[k]), str(k)))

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


def _child(node: Any, part: str, parts: List[str], create: bool) -> Any:
    key = '.'.join(parts)
    if isinstance(node, list):
        return node[_index(node, part, key)]
    if isinstance(node, dict):
        if part not in node:
            if not create:
                raise ConfigError(f"--cfg-options: no key '{key}'")
            dict.__setitem__(node, part, ConfigDict())
        return node[part]
    raise ConfigError(f"--cfg-options: '{key}' cannot be indexed: it is a {type(node).__name__}")


def _index(node: list, part: str, key: str) -> int:
    try:
        idx = int(part)
    except ValueError:
        raise ConfigError(f"--cfg-options {key}: '{part}' indexes a list; use an integer") from None
    if not -len(node) <= idx < len(node):
        raise ConfigError(f'--cfg-options {key}: index {idx} out of range for a list of '
                          f'{len(node)} items')
    return idx


def _parse_value(text: str) -> Any:
    """Python literal if it parses (``1``, ``0.1``, ``True``, ``None``, ``[1, 2]``), else a string;
    ``[a,b]`` / ``(a,b)`` / ``a,b`` with bare words become lists/tuples of parsed items."""
    low = text.strip()
    if low in ('true', 'false', 'none', 'null'):
        return {'true': True, 'false': False, 'none': None, 'null': None}[low]
    try:
        return ast.literal_eval(low)
    except (ValueError, SyntaxError):
        pass
    if len(low) >= 2 and low[0] + low[-1] in ('[]', '()'):
        items = [_parse_value(v) for v in _split_top_level(low[1:-1]) if v.strip()]
        return items if low[0] == '[' else tuple(items)
    if ',' in low:
        return [_parse_value(v) for v in _split_top_level(low)]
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


def parse_cfg_options(items: Optional[Iterable[str]]) -> Dict[str, Any]:
    """Parse CLI ``key=value`` pairs into a dict for :meth:`Config.merge_from_dict`."""
    out: Dict[str, Any] = {}
    for item in items or []:
        if '=' not in item:
            raise ConfigError(f"--cfg-options expects key=value, got '{item}'")
        key, value = item.split('=', 1)
        if not key:
            raise ConfigError(f"--cfg-options has an empty key in '{item}'")
        out[key.strip()] = _parse_value(value)
    return out


def import_custom_modules(custom_imports: Any, filename: str = '<config>') -> None:
    """Import the user modules of ``custom_imports = dict(imports=[...], allow_failed_imports=False)``."""
    if isinstance(custom_imports, (list, tuple, str)):
        custom_imports = {'imports': custom_imports}
    imports = custom_imports.get('imports', [])
    if isinstance(imports, str):
        imports = [imports]
    allow_failed = custom_imports.get('allow_failed_imports', False)
    for name in imports:
        try:
            importlib.import_module(name)
        except Exception as err:  # any failure of the user's module, reported with its name
            msg = (f"custom_imports of {filename}: could not import '{name}': "
                   f'{type(err).__name__}: {err}. Is its folder on PYTHONPATH (or the package '
                   f'installed), and does the module itself import?')
            if allow_failed:
                warnings.warn(msg)
            else:
                raise ImportError(msg) from err
