"""Filters, motion targets, FormatSample and collate on synthetic arrays."""
import numpy as np
import pytest
import torch

from bevstack.constants import DETECTION_CLASSES
from bevstack.datasets import collate
from bevstack.datasets.transforms import (Compose, FormatSample, MotionTargets,
                                          ObjectClassFilter, ObjectRangeFilter,
                                          ObjectValidFilter)
from data_test_utils import results_with_objects


def test_range_filter_keeps_every_object_key_aligned():
    res = results_with_objects(num=20, seed=2)
    boxes = res['gt_boxes'].copy()
    out = ObjectRangeFilter(box_range=(-20, -30, 25, 30))(res)
    keep = (boxes[:, 0] >= -20) & (boxes[:, 0] < 25) & (boxes[:, 1] >= -30) & (boxes[:, 1] < 30)
    assert 0 < keep.sum() < 20
    np.testing.assert_array_equal(out['gt_boxes'], boxes[keep])
    np.testing.assert_array_equal(out['instance_tokens'],
                                  np.array([f'inst{i}' for i in np.flatnonzero(keep)]))
    assert len(out['gt_traj']) == len(out['gt_labels']) == len(out['gt_past_mask']) == keep.sum()


def test_class_and_valid_filters():
    res = results_with_objects(num=30, seed=4)
    res['gt_labels'][:3] = -1  # non-detection categories
    labels = res['gt_labels'].copy()
    out = ObjectClassFilter(classes=('car', 'pedestrian'))(res)
    assert set(out['gt_labels'].tolist()) <= {0, 5} and len(out['gt_labels']) == np.isin(labels, [0, 5]).sum()
    res = results_with_objects(num=30, seed=4)
    res['gt_labels'][:3] = -1
    res['classes'] = DETECTION_CLASSES
    assert (ObjectClassFilter()(res)['gt_labels'] >= 0).all()
    res = results_with_objects(num=30, seed=4)
    pts = res['num_lidar_pts'].copy()
    assert len(ObjectValidFilter()(res)['gt_boxes']) == (pts > 0).sum()
    with pytest.raises(ValueError, match=r"unknown class.*'cars'.*valid classes.*'car'"):
        ObjectClassFilter(classes=('cars',))


def test_motion_targets_slices_and_masks():
    res = results_with_objects(num=4, fut=12, past=4)
    res['gt_traj_mask'][0, 6:] = False
    res['gt_labels'][:] = [0, 8, 5, 9]  # car, cone, pedestrian, barrier
    out = MotionTargets(fut_steps=6, past_steps=2, classes=('car', 'pedestrian'))(res)
    assert out['gt_traj'].shape == (4, 6, 2) and out['gt_past'].shape == (4, 2, 2)
    assert out['gt_traj_mask'][[0, 2]].all() and not out['gt_traj_mask'][[1, 3]].any()
    assert np.all(out['gt_traj'][[1, 3]] == 0)
    with pytest.raises(ValueError, match='needs 20 steps'):
        MotionTargets(fut_steps=20)(results_with_objects(num=2))


def _sample(num, seed):
    res = results_with_objects(num=num, seed=seed)
    res['img'] = [np.zeros((8, 16, 3), np.float32)]
    res['img_shape'] = [(8, 16)]
    res['gt_map'] = np.zeros((3, 40, 20), np.uint8)
    return Compose([dict(type='MotionTargets'), dict(type='FormatSample')])(res)


def test_format_sample_matches_the_contract():
    s = _sample(5, 0)
    assert s['img'].shape == (1, 3, 8, 16) and s['img'].dtype == torch.float32
    assert s['ego2img'].shape == (1, 4, 4) and s['ego2img'].dtype == torch.float32
    assert s['gt_boxes'].shape == (5, 9) and s['gt_boxes'].dtype == torch.float32
    assert s['gt_labels'].dtype == torch.int64 and s['gt_attrs'].dtype == torch.int64
    assert s['gt_traj'].shape == (5, 12, 2) and s['gt_traj_mask'].dtype == torch.bool
    assert s['gt_past'].shape == (5, 4, 2) and s['gt_past_mask'].shape == (5, 4)
    assert s['gt_map'].shape == (3, 40, 20) and s['gt_map'].dtype == torch.uint8
    meta = s['meta']
    for key in ('sample_token', 'scene_token', 'timestamp', 'location', 'ego2global',
                'img_shape', 'cams', 'bev_aug', 'instance_tokens'):
        assert key in meta
    assert meta['img_shape'] == (8, 16) and np.allclose(meta['bev_aug'], np.eye(4))
    assert len(meta['instance_tokens']) == 5
    empty = results_with_objects(num=0)
    out = FormatSample()(empty)
    assert out['gt_boxes'].shape == (0, 9) and out['gt_labels'].shape == (0,)


def test_collate_stacks_fixed_and_lists_variable():
    batch = collate([_sample(3, 0), _sample(0, 1), _sample(7, 2)])
    assert batch['img'].shape == (3, 1, 3, 8, 16)
    assert batch['ego2img'].shape == (3, 1, 4, 4) and batch['gt_map'].shape == (3, 3, 40, 20)
    assert [len(b) for b in batch['gt_boxes']] == [3, 0, 7]
    assert [t.shape for t in batch['gt_traj']] == [(3, 12, 2), (0, 12, 2), (7, 12, 2)]
    assert len(batch['metas']) == 3 and batch['metas'][2]['sample_token'] == 'tok0'
    bad = _sample(2, 3)
    bad['img'] = torch.zeros(1, 3, 9, 16)
    with pytest.raises(ValueError, match="'img' shapes differ"):
        collate([_sample(2, 0), bad])
    bad = _sample(2, 3)
    del bad['gt_map']
    with pytest.raises(KeyError, match="'gt_map' is missing"):
        collate([_sample(2, 0), bad])
