"""Python config files: ``_base_`` inheritance, ``_delete_``, ``ref(...)``, ``--cfg-options``, ``dump``.

A config is a ``.py`` file; its top-level names (not modules, functions or ``_private`` names)
become the config. Config files are *executed*: only load files you trust (docs/configs.md).
"""
from .configdict import Config, ConfigDict
from .errors import ConfigError, ConfigWarning
from .loading import exec_file as _exec_file
from .loading import import_custom_modules
from .merge import merge_dicts
from .overrides import parse_cfg_options
from .refs import Ref, ref

__all__ = ['Config', 'ConfigDict', 'ConfigError', 'ConfigWarning', 'Ref', 'ref', 'merge_dicts',
           'parse_cfg_options', 'import_custom_modules']
