"""LidarBEVMask (the coarse cells of CoarseFineSampler's lidar mode) on the tiny robot world."""
import numpy as np
import pytest
import torch

from bevstack.datasets import RobotBEVDataset, collate
from bevstack.datasets.transforms import LidarBEVMask
from bevstack.models.encoders.coarse_fine_sampler import CoarseFineSampler

PC_RANGE, BEV = (-10.0, -10.0, -0.5, 10.0, 10.0, 2.5), (200, 200)


def _reference_mask(root, token):
    """Per-point loop through the devkit's own poses: LiDAR -> global -> the CAM_FRONT ego frame."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.geometry_utils import transform_matrix
    from pyquaternion import Quaternion
    nusc = NuScenes('v1.0-mini', str(root), verbose=False)
    sample = nusc.get('sample', token)

    def pose_of(sd_token, table, key):
        rec = nusc.get(table, nusc.get('sample_data', sd_token)[key])
        return transform_matrix(rec['translation'], Quaternion(rec['rotation']))
    lid = sample['data']['LIDAR_TOP']
    pts = LidarPointCloud.from_file(str(root / nusc.get('sample_data', lid)['filename'])).points[:3].T
    cam = sample['data']['CAM_FRONT']
    m = np.linalg.inv(pose_of(cam, 'ego_pose', 'ego_pose_token')) @ pose_of(lid, 'ego_pose', 'ego_pose_token') @ \
        pose_of(lid, 'calibrated_sensor', 'calibrated_sensor_token')
    mask = np.zeros(BEV, bool)
    for p in pts:
        x, y, z = m[:3, :3] @ p + m[:3, 3]
        if -10 <= x < 10 and -10 <= y < 10 and -0.5 <= z <= 2.5:
            mask[int(np.floor((x + 10) / 0.1)), int(np.floor((y + 10) / 0.1))] = True
    return mask


def test_mask_equals_a_per_point_devkit_reference_and_feeds_the_lidar_mode(robot_root):
    pipeline = [dict(type='LoadMultiViewImages'), dict(type='LidarBEVMask', pc_range=PC_RANGE, bev_size=BEV),
                dict(type='FormatSemElev')]
    data = RobotBEVDataset(str(robot_root), 'v1.0-mini', 'train', pipeline)
    sample = data[0]
    ref = _reference_mask(robot_root, data.infos[0]['token'])
    assert ref.sum() > 10
    np.testing.assert_array_equal(sample['lidar_bev'].numpy(), ref)
    batch = collate([sample, data[1]])
    assert batch['lidar_bev'].shape == (2, *BEV) and batch['lidar_bev'].dtype == torch.bool
    n = int(batch['lidar_bev'][0].sum())
    sampler = CoarseFineSampler(BEV, n_coarse=n, n_fine=10, n_anchor=2, fine_patch_size=3, coarse_mode='lidar')
    cells = sampler.coarse(2, training=True, lidar_mask=batch['lidar_bev'])
    assert batch['lidar_bev'][0].flatten()[cells[0]].all()  # every coarse cell holds a LiDAR point


def test_bev_aug_moves_the_mask_and_missing_lidar_is_named(robot_root):
    data = RobotBEVDataset(str(robot_root), 'v1.0-mini', 'train')
    results = data.get_results(0)
    plain = LidarBEVMask(PC_RANGE, BEV)(dict(results))['lidar_bev']
    flipped = LidarBEVMask(PC_RANGE, BEV)(dict(results, bev_aug=np.diag([1.0, -1.0, 1.0, 1.0])))['lidar_bev']
    np.testing.assert_array_equal(flipped, plain[:, ::-1])  # y -> -y mirrors the columns
    with pytest.raises(KeyError, match="has no 'lidar_path'"):
        LidarBEVMask(PC_RANGE, BEV)(dict(results, lidar_path=None))
