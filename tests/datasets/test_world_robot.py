"""The robot world (issue 24 section 1): nuScenes tables the devkit loads, the seed's 4-camera rig,
depth / semantic images, the class map and the environment splits."""
import json

import cv2
import numpy as np
import pytest

from bevstack.datasets.bev_labels import ClassMap, backproject
from bevstack.datasets.synthetic.core.images import aux_name, read_depth_png
from bevstack.datasets.synthetic.robot.classes import CLUSTERS, ID
from bevstack.geometry import make_transform, quat_to_yaw

nuscenes = pytest.importorskip('nuscenes')
from nuscenes import NuScenes  # noqa: E402

VERSION = 'v1.0-mini'
CAMS = ('CAM_FRONT', 'CAM_LEFT', 'CAM_BACK', 'CAM_RIGHT')


@pytest.fixture(scope='module')
def nusc(robot_root):
    return NuScenes(VERSION, str(robot_root), verbose=False)


def test_devkit_loads_four_cameras_at_two_hz(nusc, robot_root):
    assert len(nusc.scene) == 6 and len(nusc.sample) == 12
    for sample in nusc.sample:
        assert set(sample['data']) == set(CAMS) | {'LIDAR_TOP'}
    yaws = {}
    for ch in CAMS:
        sd = nusc.get('sample_data', nusc.sample[0]['data'][ch])
        cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
        assert cs['translation'][2] == pytest.approx(0.6)
        intr = np.array(cs['camera_intrinsic'])
        assert 2 * np.degrees(np.arctan(sd['width'] / 2 / intr[0, 0])) == pytest.approx(90.0)
        rot = make_transform([0, 0, 0], cs['rotation'])[:3, :3]
        yaws[ch] = np.degrees(np.arctan2(rot[1, 2], rot[0, 2])) % 360  # camera z axis in the ego frame
        depth = read_depth_png(robot_root / aux_name(sd['filename'], 'depth'))
        sem = cv2.imread(str(robot_root / aux_name(sd['filename'], 'semantic')), cv2.IMREAD_UNCHANGED)
        assert depth.shape == sem.shape == (sd['height'], sd['width']) and sem.dtype == np.uint8
        assert (depth > 0).mean() > 0.4
    assert [round(yaws[ch]) % 360 for ch in CAMS] == [0, 90, 180, 270]
    scene = nusc.scene[0]
    first = nusc.get('sample', scene['first_sample_token'])
    second = nusc.get('sample', first['next'])
    assert second['timestamp'] - first['timestamp'] == 500000
    log = nusc.get('log', scene['log_token'])
    assert log['location'] == scene['name'].rsplit('-traj', 1)[0]


def test_class_map_covers_every_rendered_id(nusc, robot_root):
    cmap = ClassMap.load(robot_root / 'class_map.json')
    assert cmap.clusters == CLUSTERS and cmap.clusters[:3] == ('navigable_flat', 'navigable_rough',
                                                               'ambiguous_vegetation')
    seen = set()
    for sd in nusc.sample_data:
        if sd['sensor_modality'] == 'camera':
            seen |= set(np.unique(cv2.imread(str(robot_root / aux_name(sd['filename'], 'semantic')), 0)).tolist())
    assert seen <= set(np.nonzero(cmap.known)[0].tolist())
    assert {ID['table'], ID['bridge'], ID['asphalt']} <= seen and len(seen) >= 8


def test_no_not_in_train_frame_comes_from_a_train_environment(robot_root):
    meta = json.loads((robot_root / 'synthetic_world.json').read_text())
    env_of, roles = meta['scene_environment'], meta['environments']
    train_envs = {env_of[s] for s in meta['splits']['train']}
    assert train_envs and all(roles[e]['role'] == 'train' for e in train_envs)
    in_train = [s for s in meta['splits']['test'] if env_of[s] in train_envs]
    not_in_train = [s for s in meta['splits']['test'] if env_of[s] not in train_envs]
    assert in_train and not_in_train
    assert all(roles[env_of[s]]['role'] == 'test' for s in not_in_train)
    assert not {env_of[s] for s in meta['splits']['val']} & train_envs
    assert sorted(r['role'] for r in roles.values()) == ['test', 'train', 'val']


def test_flat_corridor_back_projects_to_minus_camera_height(nusc, robot_root):
    sample = nusc.sample[0]
    sd = nusc.get('sample_data', sample['data']['CAM_FRONT'])
    cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
    pose = nusc.get('ego_pose', sd['ego_pose_token'])
    assert pose['translation'][2] == pytest.approx(0.0)
    ego2global = make_transform(pose['translation'], pose['rotation'])
    cam2global = ego2global @ make_transform(cs['translation'], cs['rotation'])
    depth = read_depth_png(robot_root / aux_name(sd['filename'], 'depth'))
    sem = cv2.imread(str(robot_root / aux_name(sd['filename'], 'semantic')), 0)
    pts, valid = backproject(depth, np.array(cs['camera_intrinsic']), cam2global)
    floor = sem[valid] == ID['asphalt']
    assert floor.sum() > 100
    rel = pts[floor, 2] - pose['translation'][2] - cs['translation'][2]
    assert np.abs(rel + 0.6).max() < 1e-3
    assert abs(quat_to_yaw(np.array(pose['rotation']))) < 0.1  # trajectory 0 drives along +x
