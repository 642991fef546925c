"""Optimizer builder: per-module lr multipliers, weight-decay exemptions, clipping.

``optimizer = dict(type='AdamW', lr=2e-4, weight_decay=0.01,
paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))``. Parameters are grouped
by their (lr_mult, decay_mult); each group remembers ``lr_mult`` so the scheduler scales it.
"""
from __future__ import annotations

from typing import Any, Dict, Iterable, List, Tuple

import torch
from torch import nn

from ..registry import OPTIMIZERS

__all__ = ['build_optimizer', 'param_groups', 'clip_grads', 'NORM_TYPES']

for _cls in (torch.optim.AdamW, torch.optim.Adam, torch.optim.SGD):
    if _cls.__name__ not in OPTIMIZERS:
        OPTIMIZERS.register_module(module=_cls)

NORM_TYPES = (nn.modules.batchnorm._BatchNorm, nn.GroupNorm, nn.LayerNorm,
              nn.modules.instancenorm._InstanceNorm, nn.LocalResponseNorm)

# Names of scalar/1-d parameters that are not weights: no weight decay by default.
DEFAULT_NO_DECAY_KEYS = ('temperature', 'logit_scale')

PARAMWISE_KEYS = {'custom_keys', 'norm_decay_mult', 'bias_decay_mult', 'flat_decay_mult',
                  'no_decay_keys'}


def _param_multipliers(name: str, param: torch.Tensor, in_norm: bool,
                       cfg: Dict[str, Any]) -> Tuple[float, float]:
    """(lr_mult, decay_mult) of one parameter under ``paramwise_cfg``."""
    lr_mult, decay_mult = 1.0, 1.0
    custom = cfg.get('custom_keys', {}) or {}
    for key in sorted(custom, key=len, reverse=True):  # the longest matching key wins
        if key in name:
            lr_mult = float(custom[key].get('lr_mult', 1.0))
            decay_mult = float(custom[key].get('decay_mult', 1.0))
            break
    no_decay_keys = cfg.get('no_decay_keys', DEFAULT_NO_DECAY_KEYS)
    if in_norm:
        decay_mult *= float(cfg.get('norm_decay_mult', 0.0))
    elif name.endswith('bias'):
        decay_mult *= float(cfg.get('bias_decay_mult', 0.0))
    elif any(k in name for k in no_decay_keys) or param.ndim <= 1:
        decay_mult *= float(cfg.get('flat_decay_mult', 0.0))
    return lr_mult, decay_mult


def param_groups(model: nn.Module, lr: float, weight_decay: float,
                 paramwise_cfg: Dict[str, Any] | None = None) -> List[Dict[str, Any]]:
    """Trainable parameters grouped by (lr_mult, decay_mult), in model order."""
    cfg = dict(paramwise_cfg or {})
    unknown = set(cfg) - PARAMWISE_KEYS
    if unknown:
        raise KeyError(f'optimizer.paramwise_cfg: unknown keys {sorted(unknown)}; '
                       f'valid: {sorted(PARAMWISE_KEYS)}')
    groups: Dict[Tuple[float, float], Dict[str, Any]] = {}
    matched = set()
    for mod_name, module in model.named_modules():
        in_norm = isinstance(module, NORM_TYPES)
        for p_name, param in module.named_parameters(recurse=False):
            if not param.requires_grad:
                continue
            name = f'{mod_name}.{p_name}' if mod_name else p_name
            lr_mult, decay_mult = _param_multipliers(name, param, in_norm, cfg)
            matched.update(k for k in (cfg.get('custom_keys') or {}) if k in name)
            group = groups.setdefault((lr_mult, decay_mult), dict(
                params=[], param_names=[], lr=lr * lr_mult, weight_decay=weight_decay * decay_mult,
                lr_mult=lr_mult, decay_mult=decay_mult))
            group['params'].append(param)
            group['param_names'].append(name)
    unused = set(cfg.get('custom_keys') or {}) - matched
    if unused:
        raise KeyError(f'optimizer.paramwise_cfg.custom_keys {sorted(unused)} match no trainable '
                       f'parameter name of {type(model).__name__}')
    if not groups:
        raise ValueError(f'{type(model).__name__} has no trainable parameters')
    return list(groups.values())


def build_optimizer(model: nn.Module, cfg: Dict[str, Any]) -> torch.optim.Optimizer:
    """Build ``cfg`` (``type``, ``lr``, ``weight_decay``, ``paramwise_cfg``, other kwargs)."""
    cfg = dict(cfg)
    paramwise = cfg.pop('paramwise_cfg', None)
    if 'lr' not in cfg:
        raise KeyError("optimizer config needs 'lr'")
    groups = param_groups(model, float(cfg['lr']), float(cfg.get('weight_decay', 0.0)), paramwise)
    return OPTIMIZERS.build(cfg, params=groups)


def clip_grads(params: Iterable[torch.nn.Parameter], max_norm: float,
               norm_type: float = 2.0) -> torch.Tensor:
    """Clip the global gradient norm; returns the norm before clipping."""
    params = [p for p in params if p.grad is not None]
    if not params:
        return torch.tensor(0.0)
    return torch.nn.utils.clip_grad_norm_(params, max_norm=max_norm, norm_type=norm_type)
