"""Builders the train and test commands share: environment, model, datasets (loaders: ``data.py``)."""
from __future__ import annotations

import importlib
import os
import random
from typing import Any, Dict

import numpy as np
import torch

from ..errors import ConfigKeyError
from ..registry import DATASETS, MODELS, BuildError
from .data import build_dataloader, build_eval_dataloader  # noqa: F401  (the runner imports them from here)
from .dist import barrier, get_rank

__all__ = ['register_builtins', 'setup_env', 'set_seed', 'build_model', 'build_dataset', 'build_dataloader',
           'default_device', 'CREATE_DATA_HINT']

CREATE_DATA_HINT = ('create the data first: `python tools/create_data.py synthetic --out '
                    'data/synthetic` for the synthetic world, or `python tools/create_data.py '
                    'nuscenes --dataroot data/nuscenes --version v1.0-trainval` for real nuScenes '
                    '(see docs/training.md)')


BUILTIN_PACKAGES = ('bevstack.models', 'bevstack.datasets', 'bevstack.evaluation')


def register_builtins() -> None:
    """Import bevstack's model, dataset and metric packages so their registries are filled."""
    for name in BUILTIN_PACKAGES:
        importlib.import_module(name)


def default_device() -> torch.device:
    """CUDA (this process's local GPU under torchrun) when present, else CPU."""
    if torch.cuda.is_available():
        return torch.device('cuda', int(os.environ.get('LOCAL_RANK', 0)))
    return torch.device('cpu')


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def setup_env(seed: int, deterministic: bool = False, rank: int = 0) -> None:
    """Seed every RNG (offset by rank) and optionally ask torch for deterministic kernels."""
    set_seed(seed + rank)
    if deterministic:
        os.environ.setdefault('CUBLAS_WORKSPACE_CONFIG', ':4096:8')
        torch.backends.cudnn.deterministic = True
        torch.backends.cudnn.benchmark = False
        torch.use_deterministic_algorithms(True, warn_only=True)


def build_model(model_cfg: Dict[str, Any]) -> torch.nn.Module:
    if model_cfg is None:
        raise ConfigKeyError("the config has no 'model' (e.g. model = dict(type='MultiTaskBEVDetector', ...))")
    return MODELS.build(model_cfg)


def _file_missing(err: BaseException) -> bool:
    while err is not None:
        if isinstance(err, FileNotFoundError):
            return True
        err = err.__cause__ or err.__context__
    return False


def build_dataset(data_cfg: Dict[str, Any], split: str):
    """Build ``data.<split>``; a missing data root points to ``tools/create_data.py``.

    Distributed: rank 0 builds first (it may write a cache file), then the other ranks.
    """
    if data_cfg is None or split not in data_cfg:
        raise ConfigKeyError(f"the config has no 'data.{split}' dataset (data=dict({split}=dict(type=...)))")
    if get_rank() == 0:
        dataset = _build_dataset(data_cfg, split)
        barrier()
        return dataset
    barrier()
    return _build_dataset(data_cfg, split)


def _build_dataset(data_cfg: Dict[str, Any], split: str):
    try:
        return DATASETS.build(data_cfg[split], _path=f'data.{split}')
    except (FileNotFoundError, BuildError) as err:
        if _file_missing(err):
            raise FileNotFoundError(f'data.{split}: {err}\n  -> {CREATE_DATA_HINT}') from err
        raise
