"""Component registries: map a ``type=`` name in a config dict to a class and build it.

One :class:`Registry` is a named table.  Registries form a family through ``parent=``:
``HEADS = Registry('head', parent=MODELS)``.  A name is unique within its family, and any
registry of the family finds any of its names (its own table first), so ``MODELS.build``
builds a head and ``HEADS.build`` builds a user's module registered on ``MODELS``.
"""
from __future__ import annotations

import difflib
import inspect
from typing import Any, Callable, Dict, Iterator, List, Optional

from .errors import BevstackError, ConfigKeyError, UnknownTypeError

__all__ = ['Registry', 'BuildError', 'build_from_cfg', 'MODELS', 'BACKBONES', 'NECKS', 'ATTENTION',
           'ENCODERS', 'HEADS', 'TRACKERS', 'LOSSES', 'DETECTORS', 'DATASETS', 'TRANSFORMS',
           'METRICS', 'POSTPROCESSORS', 'HOOKS', 'OPTIMIZERS', 'LR_SCHEDULERS']


class BuildError(BevstackError, RuntimeError):
    """A constructor failed while building from a config; the message names the config path.

    ``bad_arguments`` is True when the config's keys do not fit the constructor's signature;
    otherwise ``__cause__`` is what the constructor raised (bevstack.cli tells bad input from bugs).
    """

    def __init__(self, message: str, bad_arguments: bool = False):
        super().__init__(message)
        self.bad_arguments = bad_arguments


class Registry:
    """A name -> class table with a decorator, lookups with suggestions and ``build(cfg)``."""

    def __init__(self, name: str, parent: Optional['Registry'] = None):
        self.name = name
        self.parent = parent
        self.children: Dict[str, 'Registry'] = {}
        self._modules: Dict[str, Any] = {}
        if parent is not None:
            parent.children[name] = self

    # ---------------------------------------------------------------- family
    @property
    def root(self) -> 'Registry':
        reg = self
        while reg.parent is not None:
            reg = reg.parent
        return reg

    def _family(self) -> Iterator['Registry']:
        """This registry first, then the rest of its family (root's subtree)."""
        yield self
        stack = [self.root]
        while stack:
            reg = stack.pop()
            if reg is not self:
                yield reg
            stack.extend(reg.children.values())

    def _owner_of(self, name: str) -> Optional['Registry']:
        for reg in self._family():
            if name in reg._modules:
                return reg
        return None

    # ---------------------------------------------------------- registration
    def register_module(self, name: Optional[str] = None, force: bool = False,
                        module: Any = None) -> Callable:
        """Register ``module`` (a class or function) under ``name`` (default: its ``__name__``).

        Works as ``@REG.register_module()``, ``@REG.register_module(name='X', force=True)``
        and ``REG.register_module(module=cls)``.
        """
        if name is not None and not isinstance(name, str):
            raise TypeError(f'{self.name}: name must be a str, got {type(name).__name__}')

        def _register(obj: Any) -> Any:
            if not callable(obj):
                raise TypeError(f'{self.name}: only classes or functions can be registered, '
                                f'got {obj!r}')
            key = name or obj.__name__
            owner = self._owner_of(key)
            if owner is not None and not force and owner._modules[key] is not obj:
                old = owner._modules[key]
                raise KeyError(
                    f"'{key}' is already registered in registry '{owner.name}' by "
                    f"{old.__module__}.{old.__qualname__}; pick another name or pass force=True")
            if owner is not None and owner is not self:
                del owner._modules[key]
            self._modules[key] = obj
            return obj

        if module is not None:
            return _register(module)
        return _register

    # --------------------------------------------------------------- lookups
    def get(self, name: str) -> Any:
        """Return the class registered as ``name`` in this family, else a ``KeyError`` with hints."""
        owner = self._owner_of(name)
        if owner is None:
            raise UnknownTypeError(self._unknown_message(name))
        return owner._modules[name]

    def __contains__(self, name: str) -> bool:
        return self._owner_of(name) is not None

    def __len__(self) -> int:
        return len(self._modules)

    def list(self, family: bool = False) -> List[str]:
        """Sorted registered names: this table only, or the whole family."""
        regs = list(self._family()) if family else [self]
        return sorted(k for reg in regs for k in reg._modules)

    def __repr__(self) -> str:
        return f'Registry(name={self.name!r}, items={self.list()})'

    def _unknown_message(self, name: str) -> str:
        names = self.list(family=True)
        close = difflib.get_close_matches(name, names, n=3, cutoff=0.5)
        hint = f' Did you mean: {", ".join(repr(c) for c in close)}?' if close else ''
        return (f"'{name}' is not registered in registry '{self.name}' (nor its family).{hint} "
                f"If '{name}' lives in your own module, decorate it with "
                f"@{self.name.upper()}S.register_module() (or the matching registry) and add "
                f"custom_imports = dict(imports=['your_pkg.your_module']) to the config so it is "
                f"imported before building. Registered here: {self.list() or names}")

    # ----------------------------------------------------------------- build
    def build(self, cfg: Any, _path: Optional[str] = None, **default_args: Any) -> Any:
        """Build ``cfg['type']`` with the remaining keys (plus ``default_args`` for absent ones)."""
        return build_from_cfg(cfg, self, default_args, _path)


def build_from_cfg(cfg: Any, registry: Registry, default_args: Optional[dict] = None,
                   path: Optional[str] = None) -> Any:
    """Pop ``type`` from a copy of ``cfg`` and call the registered class with the rest.

    ``path`` (or the ``cfg_path`` attribute that :class:`bevstack.config.ConfigDict` nodes
    carry) names the config node, e.g. ``model.heads.det.transformer``; errors quote it.
    """
    if not hasattr(cfg, 'keys'):
        raise TypeError(f'{registry.name}: a config to build must be a dict, got '
                        f'{type(cfg).__name__} {cfg!r}' + (f' at {path}' if path else ''))
    args = dict(cfg.items())
    path = path or getattr(cfg, 'cfg_path', None) or '<cfg>'
    for k, v in (default_args or {}).items():
        args.setdefault(k, v)
    if 'type' not in args:
        raise ConfigKeyError(f"{registry.name}: config at '{path}' has no 'type' key; keys: {sorted(args)}")
    obj_type = args.pop('type')
    if isinstance(obj_type, str):
        try:
            obj_cls = registry.get(obj_type)
        except KeyError as err:
            raise UnknownTypeError(f"{err.args[0]} (config path: '{path}')") from None
    elif callable(obj_type):
        obj_cls = obj_type
    else:
        raise TypeError(f"{registry.name}: 'type' at '{path}' must be a str or a class, "
                        f'got {obj_type!r}')
    try:
        return obj_cls(**args)
    except BuildError:
        raise  # an inner node already named its own path
    except Exception as err:  # re-raise with the failing node's config path
        name = getattr(obj_cls, '__name__', repr(obj_cls))
        sig, bad_args = '', False
        if isinstance(err, TypeError):
            try:
                signature = inspect.signature(obj_cls)
                sig = f' Signature: {name}{signature}.'
                bad_args = not _binds(signature, args)
            except (TypeError, ValueError):
                pass
        raise BuildError(f"registry '{registry.name}' failed to build type '{name}' at config "
                         f"path '{path}': {type(err).__name__}: {err}.{sig}", bad_args) from err


def _binds(signature: inspect.Signature, args: Dict[str, Any]) -> bool:
    """Whether ``args`` fit ``signature`` (False: the config's keys are wrong, not the code)."""
    try:
        signature.bind(**args)
    except TypeError:
        return False
    return True


# ----------------------------------------------------------------------------- the registries
# One family for everything that is an nn.Module: MODELS is its root and the children sort
# names for listings and errors.  A name is unique across the family (see Registry docstring).
# What goes where is decided once in docs/architecture.md ("Registries").
MODELS = Registry('model')
BACKBONES = Registry('backbone', parent=MODELS)   # image or BEV feature extractors
NECKS = Registry('neck', parent=MODELS)           # multi-scale feature fusion (FPN, ...)
ATTENTION = Registry('attention', parent=MODELS)  # attention operators
ENCODERS = Registry('encoder', parent=MODELS)     # sensors -> BEV (view transforms, point encoders, temporal fusion)
HEADS = Registry('head', parent=MODELS)           # task heads and their sub-networks (depth, query init)
TRACKERS = Registry('tracker', parent=MODELS)     # associate detections over frames (velocity, past tracks)
LOSSES = Registry('loss', parent=MODELS)
DETECTORS = Registry('detector', parent=MODELS)   # whole models: forward(batch, mode)

DATASETS = Registry('dataset')
TRANSFORMS = Registry('transform')
METRICS = Registry('metric')
POSTPROCESSORS = Registry('postprocessor')        # non-learned steps after a model (stereo, RANSAC, contours)
HOOKS = Registry('hook')
OPTIMIZERS = Registry('optimizer')
LR_SCHEDULERS = Registry('lr_scheduler')
