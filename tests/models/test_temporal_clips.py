"""ClipDataset: history by prev links within the window, never across scenes, consistent
augmentation, missing history images fail with file and token, collate."""
import json
import os
import random
import shutil
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'datasets'))
import data_tiny_world as tw  # noqa: E402  (the dataset area's hand-written 2-scene root)

from bevstack.datasets import SampleLoadError  # noqa: E402
from bevstack.datasets.clips import ClipDataset  # noqa: E402
from bevstack.datasets.errors import DataError  # noqa: E402

PIPELINE = [
    dict(type='LoadMultiViewImages'),
    dict(type='ResizeCropFlipImage', final_size=(48, 80), scale_range=(1.0, 1.2), flip_prob=0.5),
    dict(type='PhotometricDistortion', prob=1.0),
    dict(type='NormalizeImages'),
    dict(type='GlobalRotScaleFlipBEV', rot_range=(-0.5, 0.5), flip_y_prob=0.5),
    dict(type='ObjectRangeFilter', box_range=(-51.2, -51.2, 51.2, 51.2)),
    dict(type='ObjectClassFilter'),
    dict(type='MotionTargets'),
    dict(type='FormatSample'),
]


@pytest.fixture(scope='module')
def root(tmp_path_factory):
    root = tw.write_tiny_root(str(tmp_path_factory.mktemp('tiny_clips')))
    with open(os.path.join(root, 'v1.0-mini', 'splits.json'), 'w') as f:
        json.dump({'both': ['scene-0061', 'scene-0103']}, f)
    return root


def _clips(root, split='mini_train', pipeline=PIPELINE, **kw):
    return ClipDataset(data_root=root, version='v1.0-mini', split=split, pipeline=pipeline, **kw)


def test_history_walks_prev_links_within_the_window(root):
    clips = _clips(root)
    assert clips.history == [[], [0], [0, 1], [0, 1, 2]]
    assert _clips(root, history_seconds=1.0).history[3] == [1, 2]  # frame 0 is 1.5 s old
    assert _clips(root, num_history=2).history[3] == [1, 2]
    from bevstack.datasets.clips import _window_us
    from bevstack.models.temporal import history_window_us
    assert _window_us(1.0) == history_window_us(1.0) == 1_250_000  # one rule for clips and the cache
    sample = clips[3]
    assert sample['hist_valid'].tolist() == [False, True, True, True]
    assert sample['meta']['hist_sample_tokens'] == ['', 's0-0', 's0-1', 's0-2']
    assert sample['hist_img'].shape == (4,) + tuple(sample['img'].shape)
    assert sample['hist_img'][0].abs().sum() == 0 and sample['hist_img'][1].abs().sum() > 0
    assert np.allclose(sample['hist_ego2global'][3].numpy(), clips.infos[2]['ego2global'])


def test_augmentation_is_identical_across_the_clip(root):
    clips = _clips(root)
    augs = []
    for seed in range(3):
        random.seed(seed)
        s = clips[3]
        aug = np.asarray(s['meta']['bev_aug'])
        augs.append(aug)
        for slot in (1, 2, 3):
            assert np.allclose(s['hist_bev_aug'][slot].numpy(), aug)
            frame = slot - 1  # dataset index of that history frame
            raw_hist = np.stack([clips.infos[frame]['cams'][c]['ego2img'] for c in s['meta']['cams']])
            raw_cur = np.stack([clips.infos[3]['cams'][c]['ego2img'] for c in s['meta']['cams']])
            img_aug_hist = s['hist_ego2img'][slot].double().numpy() @ np.linalg.inv(raw_hist)
            img_aug_cur = s['ego2img'].double().numpy() @ np.linalg.inv(raw_cur)
            assert np.allclose(img_aug_hist, img_aug_cur, atol=1e-3)
    assert not np.allclose(augs[0], augs[1])  # the augmentation is really random across draws


def test_clips_never_cross_scenes(root):
    clips = _clips(root, split='both')
    scenes = [r['scene_token'] for r in clips.infos]
    assert len(set(scenes)) == 2
    first_of_second = scenes.index(scenes[-1])
    assert first_of_second > 0 and clips.history[first_of_second] == []  # follows scene 1 in order
    for i, hist in enumerate(clips.history):
        assert all(scenes[j] == scenes[i] for j in hist)
    infos = [dict(r) for r in clips.infos]
    infos[first_of_second]['prev'] = infos[first_of_second - 1]['token']  # a corrupt cache
    with pytest.raises(DataError, match='another scene'):
        clips._build_history(infos)


def test_missing_history_image_names_file_and_token(root, tmp_path):
    bad = str(tmp_path / 'bad')
    shutil.copytree(root, bad)
    victim = os.path.join(bad, 'samples', 'CAM_BACK', 's0-1__CAM_BACK.jpg')
    os.remove(victim)
    clips = _clips(bad)
    with pytest.raises(SampleLoadError) as err:
        clips[3]  # key frame s0-3 is fine; its history frame s0-1 is not
    assert victim in str(err.value) and 's0-1' in str(err.value) and err.value.sample_token == 's0-1'
    with pytest.raises(ValueError, match='skip_bad_samples'):
        _clips(bad, skip_bad_samples=True)


def test_collate_stacks_history(root):
    clips = _clips(root)
    batch = clips.collate_fn([clips[0], clips[3]])
    assert batch['hist_img'].shape[:2] == (2, 4) and batch['hist_valid'].tolist() == [
        [False] * 4, [False, True, True, True]]
    assert batch['hist_ego2global'].shape == (2, 4, 4, 4) and batch['img'].shape[0] == 2
