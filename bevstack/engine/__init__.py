"""bevstack.engine: training loop, checkpoints, optimizer/schedule builders, distributed helpers."""
from .build import build_dataset, build_model, default_device, setup_env
from .checkpoint import (CheckpointError, load_checkpoint, load_model_weights, save_checkpoint)
from .data import build_dataloader, build_eval_dataloader, build_streaming_loader
from .dist import get_rank, get_world_size, init_dist, is_main_process
from .evaluator import build_metrics, run_inference
from .logger import RunLogger
from .optim import build_optimizer, param_groups
from .runner import NonFiniteLossError, Runner, TrainingInterrupted
from .sampler import EpochSeededDataset, ResumableSampler
from .schedulers import build_scheduler

__all__ = ['Runner', 'NonFiniteLossError', 'TrainingInterrupted', 'CheckpointError',
           'build_model', 'build_dataset', 'build_dataloader', 'build_eval_dataloader', 'build_streaming_loader',
           'build_metrics', 'build_optimizer',
           'build_scheduler', 'param_groups', 'run_inference', 'save_checkpoint', 'load_checkpoint',
           'load_model_weights', 'init_dist', 'get_rank', 'get_world_size', 'is_main_process',
           'setup_env', 'default_device', 'RunLogger', 'ResumableSampler', 'EpochSeededDataset']
