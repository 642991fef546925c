"""A deterministic sampler that resumes mid-epoch, for one process or a DDP rank.

It yields ``(epoch, index)`` pairs: :class:`EpochSeededDataset` seeds every sample's random
augmentation from them, so a sample's augmentation does not depend on the worker that loads
it, on the loader's prefetching, or on whether the run was interrupted and resumed.
"""
from __future__ import annotations

import math
import random
from typing import Iterator, Tuple

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from .dist import get_rank, get_world_size

__all__ = ['ResumableSampler', 'EpochSeededDataset', 'sample_seed']


class ResumableSampler(Sampler):
    """Permutation of ``range(n)`` fixed by ``(seed, epoch)``, sharded ``[rank::world]``.

    ``set_epoch(epoch, start)`` skips this rank's first ``start`` indices (the samples the
    interrupted run already consumed). ``pad=True`` repeats indices so every rank gets the same
    count (training); ``pad=False`` leaves the last ranks shorter (evaluation, no duplicates).
    """

    def __init__(self, num_samples: int, shuffle: bool = True, seed: int = 0,
                 num_replicas: int | None = None, rank: int | None = None, pad: bool = True):
        if num_samples <= 0:
            raise ValueError(f'ResumableSampler: the dataset is empty (num_samples={num_samples})')
        self.num_samples = num_samples
        self.shuffle = shuffle
        self.seed = int(seed)
        self.num_replicas = get_world_size() if num_replicas is None else num_replicas
        self.rank = get_rank() if rank is None else rank
        self.pad = pad
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = int(epoch), int(start)

    def shard_size(self) -> int:
        """Indices this rank sees in a whole epoch."""
        if self.pad:
            return math.ceil(self.num_samples / self.num_replicas)
        return len(range(self.rank, self.num_samples, self.num_replicas))

    def _order(self) -> torch.Tensor:
        if not self.shuffle:
            return torch.arange(self.num_samples)
        gen = torch.Generator()
        gen.manual_seed(self.seed * 100003 + self.epoch)
        return torch.randperm(self.num_samples, generator=gen)

    def __iter__(self) -> Iterator[Tuple[int, int]]:
        order = self._order()
        if self.pad:
            total = self.shard_size() * self.num_replicas
            reps = math.ceil(total / self.num_samples)
            order = order.repeat(reps)[:total]
        shard = order[self.rank::self.num_replicas][self.start:]
        for idx in shard.tolist():
            yield self.epoch, idx

    def __len__(self) -> int:
        return max(self.shard_size() - self.start, 0)


def sample_seed(base_seed: int, epoch: int, index: int) -> int:
    """A 31-bit seed unique to (run seed, epoch, sample index)."""
    return (base_seed * 1_000_003 + epoch * 7_919 + index * 104_729 + 12_345) % (2 ** 31 - 1)


class EpochSeededDataset(Dataset):
    """Wrap a dataset so ``ds[(epoch, i)]`` runs ``ds[i]`` with RNGs seeded from (seed, epoch, i).

    The caller's torch / numpy / python RNG states are restored afterwards, so loading in the
    main process (``workers_per_gpu=0``) does not disturb the training RNG streams.
    """

    def __init__(self, dataset: Dataset, seed: int):
        self.dataset = dataset
        self.seed = int(seed)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getattr__(self, name):
        if name == 'dataset':  # during unpickling in workers
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __getitem__(self, key):
        epoch, index = key if isinstance(key, tuple) else (0, key)
        states = (torch.get_rng_state(), np.random.get_state(), random.getstate())
        seed = sample_seed(self.seed, epoch, index)
        torch.default_generator.manual_seed(seed)  # CPU stream only; CUDA streams untouched
        np.random.seed(seed)
        random.seed(seed)
        try:
            return self.dataset[index]
        finally:
            torch.set_rng_state(states[0])
            np.random.set_state(states[1])
            random.setstate(states[2])
