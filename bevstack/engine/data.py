"""The engine's data loading: training and evaluation loaders, and the scene-ordered loader that a
streaming (temporal) model evaluates with.

Every loader yields ``(epoch, index)`` keys into :class:`EpochSeededDataset`, so a sample's
augmentation depends only on the seed, the epoch and the index.  A temporal model in eval mode
keeps the previous BEVs of the current scene in a cache (``TemporalBEVEncoder.stream_history``),
so its loader must yield each scene's key frames consecutively and in time order; under DDP
:class:`SceneShardSampler` gives every rank whole scenes instead of every world-th sample.
"""
from __future__ import annotations

from typing import Callable, Iterator, List, Optional, Tuple

import torch
from torch.utils.data import DataLoader, Sampler

from .dist import get_rank, get_world_size
from .sampler import EpochSeededDataset, ResumableSampler

__all__ = ['collate_for', 'build_dataloader', 'build_eval_dataloader', 'scene_order', 'SceneShardSampler',
           'build_streaming_loader']


def collate_for(dataset) -> Callable:
    """The dataset's own ``collate_fn``, else bevstack's default collate."""
    fn = getattr(dataset, 'collate_fn', None)
    if fn is not None:
        return fn
    from ..datasets.collate import collate
    return collate


def build_dataloader(dataset, samples_per_gpu: int, workers_per_gpu: int, seed: int,
                     train: bool, shuffle: Optional[bool] = None) -> DataLoader:
    """A loader over ``(epoch, index)`` keys from a :class:`ResumableSampler`.

    Training pads shards to equal length and drops the last partial batch; evaluation keeps
    every sample exactly once.
    """
    sampler = ResumableSampler(len(dataset), shuffle=train if shuffle is None else shuffle,
                               seed=seed, pad=train)
    drop_last = train and sampler.shard_size() >= samples_per_gpu
    return DataLoader(EpochSeededDataset(dataset, seed), batch_size=samples_per_gpu,
                      sampler=sampler, num_workers=workers_per_gpu, collate_fn=collate_for(dataset),
                      drop_last=drop_last, pin_memory=torch.cuda.is_available(),
                      generator=torch.Generator(),  # keeps the global RNG untouched per epoch
                      persistent_workers=False)


def build_eval_dataloader(model, dataset, samples_per_gpu: int, workers_per_gpu: int,
                          seed: int = 0) -> DataLoader:
    """The evaluation loader for ``model``: a streaming (temporal) model gets whole scenes in time
    order, rank r of w taking scenes r, r + w, ... (docs/temporal.md); others the plain loader."""
    from ..models.temporal.streaming import is_streaming_model
    if is_streaming_model(model):
        return build_streaming_loader(dataset, samples_per_gpu, workers_per_gpu, seed,
                                      num_replicas=get_world_size(), rank=get_rank())
    return build_dataloader(dataset, samples_per_gpu, workers_per_gpu, seed, train=False)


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
    """Yields ``(epoch, index)`` keys scene by scene in time order; rank r of w gets scenes
    r, r + w, ... (every frame exactly once overall)."""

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


def build_streaming_loader(dataset, samples_per_gpu: int = 1, workers_per_gpu: int = 0, seed: int = 0,
                           num_replicas: int = 1, rank: int = 0) -> DataLoader:
    """An evaluation loader over whole scenes in time order (drop-in for the plain eval loader)."""
    sampler = SceneShardSampler(dataset, num_replicas, rank)
    return DataLoader(EpochSeededDataset(dataset, seed), batch_size=max(1, int(samples_per_gpu)),
                      sampler=sampler, num_workers=workers_per_gpu, collate_fn=collate_for(dataset),
                      drop_last=False, persistent_workers=False)
