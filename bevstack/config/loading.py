"""Reading config files: executing one file, its ``_base_`` chain, and ``custom_imports``.

Config files are *executed* as Python: only load files you trust (docs/configs.md).
"""
from __future__ import annotations

import importlib
import os
import sys
import warnings
from typing import Any, Dict, Sequence

from .errors import ConfigError
from .merge import merge_dicts, warn_new_keys
from .refs import Ref, substitute_base_refs

__all__ = ['BASE_KEY', 'exec_file', 'load_with_bases', 'import_custom_modules']

BASE_KEY = '_base_'


def exec_file(filename: str) -> Dict[str, Any]:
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
    except ConfigError:
        raise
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
            and (isinstance(v, Ref) or not callable(v)) and not isinstance(v, type(sys))}


def load_with_bases(filename: str, chain: Sequence[str] = ()) -> Dict[str, Any]:
    """The file merged onto its merged bases; late ``ref(...)`` values are left for the caller."""
    filename = os.path.abspath(os.path.expanduser(filename))
    if filename in chain:
        cycle = ' -> '.join(list(chain[chain.index(filename):]) + [filename])
        raise ConfigError(f'_base_ cycle in configs: {cycle}')
    if not os.path.isfile(filename):
        via = f' (included via {" -> ".join(chain)})' if chain else ''
        raise ConfigError(f'config file not found: {filename}{via}')
    if not filename.endswith('.py'):
        raise ConfigError(f'config files must be Python (.py): {filename}')
    raw = exec_file(filename)
    bases = raw.pop(BASE_KEY, [])
    if isinstance(bases, str):
        bases = [bases]
    if not isinstance(bases, (list, tuple)) or not all(isinstance(b, str) for b in bases):
        raise ConfigError(f'{filename}: _base_ must be a path or a list of paths, got {bases!r}')
    merged: Dict[str, Any] = {}
    for base in bases:
        base_path = os.path.join(os.path.dirname(filename), base)
        merged = merge_dicts(merged, load_with_bases(base_path, list(chain) + [filename]))
    raw = substitute_base_refs(raw, merged, filename)
    if bases:
        warn_new_keys(merged, raw, filename)
    return merge_dicts(merged, raw)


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
