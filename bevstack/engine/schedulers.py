"""Per-iteration learning-rate schedules: cosine annealing with linear warm-up, constant.

``lr_config = dict(policy='cosine', warmup_iters=500, warmup_ratio=1/3, min_lr_ratio=1e-3)``.
The lr of a group is ``initial_lr * factor(iter)`` where ``initial_lr = lr * lr_mult``.
"""
from __future__ import annotations

import math
from typing import Any, Dict

import torch

from ..registry import LR_SCHEDULERS

__all__ = ['IterScheduler', 'CosineWarmupLR', 'ConstantWarmupLR', 'build_scheduler']


class IterScheduler:
    """Base: ``step()`` after each optimizer step sets every group's lr for the next one."""

    def __init__(self, optimizer: torch.optim.Optimizer, total_iters: int, warmup_iters: int = 0,
                 warmup_ratio: float = 1.0 / 3):
        if total_iters <= 0:
            raise ValueError(f'lr schedule: total_iters must be > 0, got {total_iters}')
        if not 0.0 < warmup_ratio <= 1.0:
            raise ValueError(f'lr_config.warmup_ratio must be in (0, 1], got {warmup_ratio}')
        self.optimizer = optimizer
        self.total_iters = int(total_iters)
        self.warmup_iters = int(warmup_iters)
        self.warmup_ratio = float(warmup_ratio)
        self.last_iter = 0
        for group in optimizer.param_groups:
            group.setdefault('initial_lr', group['lr'])
        self._apply()

    def regular_factor(self, it: int) -> float:
        raise NotImplementedError

    def factor(self, it: int) -> float:
        f = self.regular_factor(it)
        if it < self.warmup_iters:  # linear from warmup_ratio to 1 (scaling the regular schedule)
            f *= self.warmup_ratio + (1.0 - self.warmup_ratio) * it / self.warmup_iters
        return f

    def _apply(self) -> None:
        f = self.factor(self.last_iter)
        for group in self.optimizer.param_groups:
            group['lr'] = group['initial_lr'] * f

    def step(self) -> None:
        self.last_iter += 1
        self._apply()

    def get_lr(self) -> list:
        return [g['lr'] for g in self.optimizer.param_groups]

    def state_dict(self) -> Dict[str, Any]:
        return dict(last_iter=self.last_iter, total_iters=self.total_iters,
                    warmup_iters=self.warmup_iters, warmup_ratio=self.warmup_ratio)

    def load_state_dict(self, state: Dict[str, Any]) -> None:
        self.last_iter = int(state['last_iter'])
        self._apply()


@LR_SCHEDULERS.register_module()
class CosineWarmupLR(IterScheduler):
    """Cosine from 1 to ``min_lr_ratio`` over ``total_iters``, with a linear warm-up."""

    def __init__(self, optimizer, total_iters, warmup_iters=0, warmup_ratio=1.0 / 3,
                 min_lr_ratio=1e-3):
        self.min_lr_ratio = float(min_lr_ratio)
        super().__init__(optimizer, total_iters, warmup_iters, warmup_ratio)

    def regular_factor(self, it: int) -> float:
        progress = min(it, self.total_iters) / self.total_iters
        return self.min_lr_ratio + (1 - self.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


@LR_SCHEDULERS.register_module()
class ConstantWarmupLR(IterScheduler):
    """Constant lr after a linear warm-up."""

    def regular_factor(self, it: int) -> float:
        return 1.0


@LR_SCHEDULERS.register_module()
class PolyWarmupLR(IterScheduler):
    """(1 - it / total_iters) ** power down to ``min_lr_ratio``, with a linear warm-up (mmseg's poly)."""

    def __init__(self, optimizer, total_iters, warmup_iters=0, warmup_ratio=1e-6, power=1.0,
                 min_lr_ratio=0.0):
        self.power, self.min_lr_ratio = float(power), float(min_lr_ratio)
        super().__init__(optimizer, total_iters, warmup_iters, warmup_ratio)

    def regular_factor(self, it: int) -> float:
        progress = min(it, self.total_iters) / self.total_iters
        return max((1 - progress) ** self.power, self.min_lr_ratio)


POLICIES = {'cosine': 'CosineWarmupLR', 'constant': 'ConstantWarmupLR', 'poly': 'PolyWarmupLR'}


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: Dict[str, Any] | None,
                    total_iters: int) -> IterScheduler:
    """Build from ``lr_config`` (``policy`` is 'cosine', 'constant' or 'poly', or a registered ``type``)."""
    cfg = dict(cfg or dict(policy='constant'))
    policy = cfg.pop('policy', None)
    if 'type' not in cfg:
        if policy not in POLICIES:
            raise KeyError(f"lr_config.policy '{policy}' is unknown; valid: {sorted(POLICIES)} "
                           f"(or give a registered type=: {LR_SCHEDULERS.list()})")
        cfg['type'] = POLICIES[policy]
    cfg.pop('by_epoch', None)  # schedules are always per iteration
    return LR_SCHEDULERS.build(cfg, optimizer=optimizer, total_iters=total_iters)
