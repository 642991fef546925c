"""RobotBEVDataset, LoadBEVLabels, RotateFlipBEVLabels, FormatSemElev and CoarseFineBEVDetector on
the tiny robot world (issue 24 section 3)."""
import json

import numpy as np
import pytest
import torch

import bevstack.models  # noqa: F401  (registers the model parts)
from bevstack.datasets import RobotBEVDataset, collate
from bevstack.datasets.errors import SampleLoadError
from bevstack.datasets.robot_dataset import label_classes
from bevstack.datasets.synthetic.robot.classes import CLUSTERS
from bevstack.datasets.transforms.bev_labels import LoadBEVLabels, RotateFlipBEVLabels, warp_label_layers
from bevstack.evaluation import SemanticElevationMetric
from bevstack.geometry import bev_aug_matrix
from bevstack.registry import DETECTORS

VERSION = 'v1.0-mini'
PIPELINE = [dict(type='LoadMultiViewImages'), dict(type='NormalizeImages'), dict(type='LoadBEVLabels'),
            dict(type='FormatSemElev')]


def test_dataset_splits_carry_the_in_train_flag(robot_labels, robot_root):
    train = RobotBEVDataset(str(robot_root), VERSION, 'train', PIPELINE)
    test = RobotBEVDataset(str(robot_root), VERSION, 'test', PIPELINE, test_mode=True)
    assert len(train) == 2 and len(test) == 6 and all(r['in_train'] for r in train.infos)
    flags = {r['scene_name']: r['in_train'] for r in test.infos}
    assert sorted(flags.values()) == [False, False, True]  # per scene: one in-train, two test-only
    sample = test[0]
    assert sample['img'].shape == (4, 3, 72, 96) and sample['gt_sem'].shape == (200, 200)
    assert sample['gt_elev'].dtype == torch.float32 and 'in_train' in sample['meta']
    assert train.CLASSES == CLUSTERS  # the label ids' names, from the labels' params.json


def test_classes_come_from_the_labels_params_then_the_class_map(robot_root, tmp_path):
    labels = tmp_path / 'bev_labels'
    labels.mkdir()
    assert label_classes(labels, tmp_path / 'class_map.json') == ()  # neither file: no names
    assert label_classes(labels, robot_root / 'class_map.json') == CLUSTERS
    (labels / 'params.json').write_text(json.dumps({'config': {}, 'clusters': ['free', 'blocked']}))
    assert label_classes(labels, robot_root / 'class_map.json') == ('free', 'blocked')  # the labels' own map wins


def test_missing_labels_name_the_file_and_token(robot_root, tmp_path):
    with pytest.raises(SampleLoadError, match='abc.npz of sample abc do not exist; run tools/create_bev_labels.py'):
        LoadBEVLabels()(dict(token='abc', data_root=str(tmp_path)))
    labels = tmp_path / 'bev_labels'
    labels.mkdir()
    (labels / 'cut.npz').write_bytes(b'PK\x03\x04 cut here')  # a zip header and nothing after it
    with pytest.raises(SampleLoadError, match='cut.npz of sample cut cannot be read'):
        LoadBEVLabels()(dict(token='cut', data_root=str(tmp_path)))


def test_rotate_flip_moves_every_label_layer_with_ego2img():
    n, res = 20, 0.5
    results = dict(gt_sem=np.zeros((n, n), np.uint8), gt_elev=np.full((n, n), np.nan, np.float32),
                   gt_ceiling=np.full((n, n), np.nan, np.float32), bev_label_meta=dict(range=10.0, res=res))
    results['gt_sem'][15, 12] = 3  # the cell at x = 2.75, y = 1.25
    results['gt_elev'][15, 12] = 0.4
    aug = bev_aug_matrix(np.pi / 2)  # (x, y) -> (-y, x): the cell goes to x = -1.25, y = 2.75
    warp_label_layers(results, aug)
    assert results['gt_sem'][7, 15] == 3 and results['gt_sem'].sum() == 3
    assert results['gt_elev'][7, 15] == pytest.approx(0.4) and np.isfinite(results['gt_elev']).sum() == 1
    flip = dict(gt_sem=np.arange(n * n).reshape(n, n).astype(np.float32) % 251, bev_label_meta=dict(range=10.0, res=res))
    before = flip['gt_sem'].copy()
    warp_label_layers(flip, bev_aug_matrix(0.0, 1.0, flip_y=True))
    assert np.array_equal(flip['gt_sem'], before[:, ::-1])
    ego2img = np.eye(4)[None].repeat(2, 0)
    ego2img[:, 0, 1] = 3.0
    out = RotateFlipBEVLabels(rotations=(90,), flip_x=0.0, flip_y=0.0)(dict(results, ego2img=ego2img.copy()))
    p = np.array([1.0, 2.0, 0.5, 1.0])
    assert np.allclose(out['ego2img'] @ (out['bev_aug'] @ p), ego2img @ p)


def test_coarse_fine_detector_trains_and_predicts(robot_labels, robot_root):
    torch.manual_seed(0)
    data = RobotBEVDataset(str(robot_root), VERSION, 'train', PIPELINE)
    batch = collate([data[0], data[1]])
    model = DETECTORS.build(dict(
        type='CoarseFineBEVDetector',
        img_backbone=dict(type='ResNet', depth=18, out_indices=(1, 2), frozen_stages=-1, norm_eval=False, init_cfg=None),
        img_neck=dict(type='FPN', in_channels=[128, 256], out_channels=16, num_outs=2),
        sampler=dict(type='CoarseFineSampler', bev_size=(200, 200), n_coarse=400, n_fine=300, n_anchor=10,
                     fine_patch_size=5),
        pulling=dict(type='SparseFeaturePulling', pc_range=(-10.0, -10.0, -0.5, 10.0, 10.0, 2.5), bev_size=(200, 200),
                     in_channels=16, out_channels=16, n_heights=4),
        bev_backbone=dict(type='BEVUNet', in_channels=16, channels=(16, 16, 32), out_channels=16),
        heads=dict(sem=dict(type='SemanticBEVHead', in_channels=16, mid_channels=16),
                   elev=dict(type='ElevationBinHead', in_channels=16, mid_channels=16))))
    model.train()
    losses = model(batch, mode='loss')
    assert 0 < losses['sampled_fraction'] <= 700 / 40000
    total = losses['sem.loss_sem'] + losses['elev.loss_elev']
    total.backward()
    assert torch.isfinite(total) and model.pulling.compress.weight.grad.abs().sum() > 0
    model.eval()
    preds = model(batch, mode='predict')
    assert preds[0]['sem_labels'].shape == (200, 200) and preds[0]['elev'].shape == (200, 200)
    metric = SemanticElevationMetric(num_classes=5)
    metric.process(batch, preds)
    out = metric.compute()
    assert out['semelev/frames_in'] == 2 and 0 <= out['semelev/mIoU_in'] <= 1 and out['semelev/MAE_in'] >= 0
