"""build_eval_dataloader: a streaming model gets whole scenes in time order per DDP rank."""
import torch.nn as nn

import bevstack.engine.data as data_mod


class StreamingStub(nn.Module):
    """Has the two hooks by which bevstack recognises a streaming (temporal) model."""

    stream_history = True

    def reset_cache(self):
        pass


class ScenesDataset:
    """Two scenes whose frames are interleaved and out of time order in dataset order."""

    def __init__(self):
        self.infos = [dict(scene_token=s, timestamp=t) for s, t in
                      [('a', 3), ('b', 1), ('a', 1), ('b', 2), ('a', 2), ('b', 3)]]

    def __len__(self):
        return len(self.infos)

    def __getitem__(self, idx):
        return idx


def _order(loader):
    return [key[1] for key in loader.sampler]  # (epoch, index) keys


def test_streaming_model_gets_scene_shards_in_time_order(monkeypatch):
    data = ScenesDataset()
    monkeypatch.setattr(data_mod, 'get_world_size', lambda: 2)
    orders = []
    for rank in (0, 1):
        monkeypatch.setattr(data_mod, 'get_rank', lambda rank=rank: rank)
        orders.append(_order(data_mod.build_eval_dataloader(StreamingStub(), data, 2, 0)))
    assert orders == [[2, 4, 0], [1, 3, 5]]  # scene a on rank 0, scene b on rank 1, time order


def test_plain_model_keeps_every_sample_once_in_dataset_order():
    loader = data_mod.build_eval_dataloader(nn.Linear(1, 1), ScenesDataset(), 2, 0)
    assert sorted(_order(loader)) == list(range(6)) and _order(loader) == list(range(6))
