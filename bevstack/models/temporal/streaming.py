"""Streaming inference helpers: scenes in temporal order, whole scenes per rank, cache resets.

A temporal model in eval mode keeps the previous BEVs of the current scene in a cache
(``TemporalBEVEncoder.stream_history``), so its loader must yield each scene's key frames
consecutively and in time order.  One process: the engine's unshuffled loader already does
(the info cache is ordered by scene then time).  DDP: use :class:`SceneShardSampler`, which
gives every rank whole scenes instead of every world-th sample.
"""
from __future__ import annotations

from typing import Iterator, List, Sequence, Tuple

import torch.nn as nn
from torch.utils.data import DataLoader, Sampler

__all__ = ['scene_order', 'SceneShardSampler', 'is_streaming_model', 'reset_streaming',
           'build_streaming_loader']


def scene_order(dataset) -> List[List[int]]:
    """Dataset indices grouped by scene (dataset order of first appearance), each in time order."""
    infos = getattr(dataset, 'infos', None)
    if infos is None:
        raise TypeError(f'scene_order: {type(dataset).__name__} has no `infos` (scene_token, timestamp per '
                        f'key frame); streaming needs a NuScenesDataset-like dataset')
    scenes: dict = {}
    for i, rec in enumerate(infos):
        scenes.setdefault(rec['scene_token'], []).append(i)
    return [sorted(idx, key=lambda i: int(infos[i]['timestamp'])) for idx in scenes.values()]


class SceneShardSampler(Sampler):
    """Yields ``(epoch, index)`` keys (the engine's ``EpochSeededDataset`` contract) scene by scene
    in time order; rank r of w gets scenes r, r + w, ... (every frame exactly once overall)."""

    def __init__(self, dataset, num_replicas: int = 1, rank: int = 0):
        if not 0 <= rank < num_replicas:
            raise ValueError(f'SceneShardSampler: rank {rank} outside [0, {num_replicas})')
        self.scenes = scene_order(dataset)[rank::num_replicas]
        self.epoch = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        if start:
            raise ValueError('SceneShardSampler cannot resume mid-epoch (a scene must stream from its start)')
        self.epoch = int(epoch)

    def __iter__(self) -> Iterator[Tuple[int, int]]:
        for scene in self.scenes:
            for idx in scene:
                yield self.epoch, idx

    def __len__(self) -> int:
        return sum(len(s) for s in self.scenes)


def _streaming_modules(model: nn.Module) -> Sequence[nn.Module]:
    target = model.module if hasattr(model, 'module') else model
    return [m for m in target.modules() if hasattr(m, 'stream_history') and hasattr(m, 'reset_cache')]


def is_streaming_model(model: nn.Module) -> bool:
    """True when the model keeps a streaming cache (its loader must follow scene order)."""
    return bool(_streaming_modules(model))


def reset_streaming(model: nn.Module) -> None:
    """Clear every streaming cache of ``model`` (call before an inference pass)."""
    for module in _streaming_modules(model):
        module.reset_cache()


def build_streaming_loader(dataset, samples_per_gpu: int = 1, workers_per_gpu: int = 0, seed: int = 0,
                           num_replicas: int = 1, rank: int = 0) -> DataLoader:
    """An evaluation loader over whole scenes in time order (drop-in for the engine's eval loader)."""
    from bevstack.engine.build import _collate_for
    from bevstack.engine.sampler import EpochSeededDataset
    sampler = SceneShardSampler(dataset, num_replicas, rank)
    return DataLoader(EpochSeededDataset(dataset, seed), batch_size=max(1, int(samples_per_gpu)),
                      sampler=sampler, num_workers=workers_per_gpu, collate_fn=_collate_for(dataset),
                      drop_last=False, persistent_workers=False)

