"""NuScenesDataset on the hand-written root: auto-built cache, splits, contract samples, collate,
bad samples (error / counted skip), config errors."""
import os
import shutil

import numpy as np
import pytest
import torch

import data_tiny_world as tw
from bevstack.constants import CAMERAS
from bevstack.datasets import DataError, NuScenesDataset, SampleLoadError, collate
from bevstack.registry import DATASETS

PIPELINE = [
    dict(type='LoadMultiViewImages'),
    dict(type='ResizeCropFlipImage', final_size=(48, 80), scale_range=(1.0, 1.1), flip_prob=0.5),
    dict(type='PhotometricDistortion'),
    dict(type='NormalizeImages'),
    dict(type='GlobalRotScaleFlipBEV'),
    dict(type='ObjectRangeFilter', box_range=(-51.2, -51.2, 51.2, 51.2)),
    dict(type='ObjectClassFilter'),
    dict(type='MotionTargets'),
    dict(type='FormatSample'),
]


@pytest.fixture(scope='module')
def root(tmp_path_factory):
    return tw.write_tiny_root(str(tmp_path_factory.mktemp('tiny_ds')))


def test_auto_builds_cache_and_selects_split(root, capsys):
    ds = DATASETS.build(dict(type='NuScenesDataset', data_root=root, split='mini_train',
                             pipeline=PIPELINE))
    assert 'building it' in capsys.readouterr().out
    assert os.path.isfile(os.path.join(root, 'bevstack_infos_v1.0-mini.npz'))
    assert len(ds) == 4 and {r['scene_name'] for r in ds.infos} == {'scene-0061'}
    val = NuScenesDataset(root, split='mini_val', test_mode=True)
    assert 'building' not in capsys.readouterr().out  # reused
    assert len(val) == 4 and val.infos[0]['scene_name'] == 'scene-0103'
    assert ds.get_scene_order() == [('scene0', [0, 1, 2, 3])]
    assert (ds.data_root, ds.version, ds.split) == (root, 'v1.0-mini', 'mini_train')


def test_samples_follow_the_contract_and_collate(root):
    ds = NuScenesDataset(root, split='mini_train', pipeline=PIPELINE)
    s = ds[1]
    assert s['img'].shape == (6, 3, 48, 80) and s['img'].dtype == torch.float32
    assert s['ego2img'].shape == (6, 4, 4) and s['gt_boxes'].shape == (2, 9)
    assert s['gt_labels'].tolist() == [0, 5] and s['gt_traj'].shape == (2, 12, 2)
    meta = s['meta']
    assert meta['sample_token'] == 's0-1' and meta['cams'] == list(CAMERAS)
    assert meta['img_shape'] == (48, 80) and meta['location'] == 'boston-seaport'
    # the stored GT moved by the recorded BEV augmentation gives the sample's boxes
    aug = np.asarray(meta['bev_aug'])
    raw = ds.infos[1]['gt_boxes'][:, :3]
    np.testing.assert_allclose(s['gt_boxes'][:, :3].numpy(), raw @ aug[:3, :3].T + aug[:3, 3],
                               atol=1e-4)
    batch = collate([ds[0], ds[1], ds[3]])
    assert batch['img'].shape == (3, 6, 3, 48, 80)
    assert [len(b) for b in batch['gt_boxes']] == [1, 2, 1]  # frame 0: car (animal dropped)
    assert [m['sample_token'] for m in batch['metas']] == ['s0-0', 's0-1', 's0-3']


def test_bad_image_is_an_error_or_a_counted_skip(root, tmp_path):
    bad_root = str(tmp_path / 'bad')
    shutil.copytree(root, bad_root)
    victim = os.path.join(bad_root, 'samples', 'CAM_FRONT_LEFT', 's0-2__CAM_FRONT_LEFT.jpg')
    with open(victim, 'wb') as f:
        f.write(b'\x00garbage')
    strict = NuScenesDataset(bad_root, split='mini_train', pipeline=PIPELINE)
    with pytest.raises(SampleLoadError, match=r's0-2__CAM_FRONT_LEFT\.jpg.*sample s0-2.*corrupt'):
        strict[2]
    lenient = NuScenesDataset(bad_root, split='mini_train', pipeline=PIPELINE,
                              skip_bad_samples=True)
    with pytest.warns(UserWarning, match=r'skipped sample s0-2 \(1 skipped'):
        sample = lenient[2]
    assert sample['meta']['sample_token'] == 's0-3' and list(lenient.skipped) == ['s0-2']
    with pytest.raises(ValueError, match='refused in test_mode'):
        NuScenesDataset(bad_root, split='mini_val', test_mode=True, skip_bad_samples=True)


def test_config_errors_list_valid_values(root, tmp_path):
    with pytest.raises(ValueError, match=r"unknown class.*'lorry'.*valid classes.*'truck'"):
        NuScenesDataset(root, classes=('car', 'lorry'))
    with pytest.raises(DataError, match=r"split 'train' needs a version ending in 'trainval'"):
        NuScenesDataset(root, split='train')
    with pytest.raises(DataError, match=r"unknown split 'mini_tran'.*mini_train"):
        NuScenesDataset(root, split='mini_tran')
    with pytest.raises(DataError, match=r'no nuScenes tables.*create_data.py synthetic --out DIR'):
        NuScenesDataset(str(tmp_path / 'empty'))
    with pytest.raises(DataError, match='does not exist.*create_data.py nuscenes'):
        NuScenesDataset(root, info_path=str(tmp_path / 'nope.npz'))


def test_own_cache_is_rebuilt_when_stale_or_unreadable(root, tmp_path, capsys):
    work = str(tmp_path / 'work')
    shutil.copytree(root, work)
    NuScenesDataset(work)
    cache = os.path.join(work, 'bevstack_infos_v1.0-mini.npz')
    with open(os.path.join(work, 'v1.0-mini', 'sample.json'), 'a') as f:
        f.write('\n')
    capsys.readouterr()
    assert len(NuScenesDataset(work)) == 4
    out = capsys.readouterr().out
    assert 'stale' in out and 'Rebuilding' in out
    with open(cache, 'wb') as f:
        f.write(b'junk')
    assert len(NuScenesDataset(work)) == 4
    assert 'unreadable' in capsys.readouterr().out
    with open(cache, 'wb') as f:
        f.write(b'junk')
    with pytest.raises(DataError, match='unreadable'):  # a user-given cache is never replaced
        NuScenesDataset(work, info_path=cache)
