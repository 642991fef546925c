"""Info cache on a hand-written nuScenes root with known answers: frames, trajectories,
camera matrices (against the devkit's own projection), round trip, refusals, bad input."""
import os
import shutil

import numpy as np
import pytest

import data_tiny_world as tw
from bevstack.constants import ATTRIBUTES, CAMERAS, DETECTION_CLASSES
from bevstack.datasets import DataError, InfoCacheMismatch
from bevstack.datasets.info_cache import (build_infos, create_info_cache, load_info_cache,
                                          save_info_cache, table_fingerprint)

VERSION = 'v1.0-mini'


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    from nuscenes.nuscenes import NuScenes
    root = str(tw.write_tiny_root(str(tmp_path_factory.mktemp('tiny_nusc'))))
    nusc = NuScenes(version=VERSION, dataroot=root, verbose=False)
    path = create_info_cache(root, VERSION, nusc=nusc, verbose=False)
    infos, header = load_info_cache(path, root, VERSION)
    return dict(root=root, nusc=nusc, path=path, infos=infos, header=header)


def _to_ego(points, k, moving=True):
    """Hand-made global -> ego of scene-0061 key frame k (yaw-only pose)."""
    c, s = np.cos(tw.EGO_YAW), np.sin(tw.EGO_YAW)
    rot_t = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    return (np.atleast_2d(points) - tw.ego_position(k, moving)) @ rot_t.T


def test_records_order_and_known_boxes(tiny):
    infos = tiny['infos']
    assert [r['scene_name'] for r in infos] == ['scene-0061'] * 4 + ['scene-0103'] * 4
    assert [r['frame_idx'] for r in infos] == [0, 1, 2, 3] * 2
    assert all(np.diff([r['timestamp'] for r in infos[:4]]) == tw.DT)
    rec = infos[1]
    assert rec['location'] == 'boston-seaport' and rec['prev'] == infos[0]['token']
    assert list(rec['gt_names']) == ['car', 'pedestrian']
    assert rec['gt_labels'].tolist() == [DETECTION_CLASSES.index('car'),
                                         DETECTION_CLASSES.index('pedestrian')]
    assert rec['gt_attrs'].tolist() == [ATTRIBUTES.index('vehicle.moving'),
                                        ATTRIBUTES.index('pedestrian.standing')]
    car = rec['gt_boxes'][0]
    np.testing.assert_allclose(car[:3], _to_ego(tw.car_position(1), 1)[0], atol=1e-9)
    np.testing.assert_allclose(car[3:6], [2, 4.5, 1.6])
    assert car[6] == pytest.approx(-tw.EGO_YAW)
    c, s = np.cos(tw.EGO_YAW), np.sin(tw.EGO_YAW)
    np.testing.assert_allclose(car[7:9], [2 * c, -2 * s], atol=1e-9)  # 2 m/s along global x
    assert rec['valid_flag'].tolist() == [True, False]  # the pedestrian has no points
    first = infos[0]  # the animal: not a detection class, single annotation -> no velocity
    animal = list(first['gt_names']).index('animal')
    assert first['gt_labels'][animal] == -1 and not first['velocity_valid'][animal]
    assert np.all(first['gt_boxes'][animal, 7:9] == 0)


def test_trajectories_offsets_and_masks(tiny):
    rec = tiny['infos'][1]
    fut, fut_mask = rec['gt_fut_traj'], rec['gt_fut_mask']
    assert fut.shape == (2, 12, 2) and rec['gt_past_traj'].shape == (2, 4, 2)
    assert fut_mask[0].tolist() == [True, True] + [False] * 10  # car seen in frames 2, 3
    want = _to_ego(tw.car_position(np.array([[2], [3]])).reshape(-1, 3) * 1.0, 1)
    here = _to_ego(tw.car_position(1), 1)
    np.testing.assert_allclose(fut[0, :2], (want - here)[:, :2], atol=1e-9)
    assert np.all(fut[0, 2:] == 0)
    assert rec['gt_past_mask'][0].tolist() == [False, False, False, True]  # newest last
    np.testing.assert_allclose(rec['gt_past_traj'][0, 3],
                               (_to_ego(tw.car_position(0), 1) - here)[0, :2], atol=1e-9)
    assert fut_mask[1].tolist() == [True] + [False] * 11  # pedestrian only in frames 1-2
    np.testing.assert_allclose(fut[1, 0], 0, atol=1e-9)  # standing still
    assert not rec['gt_past_mask'][1].any()


def test_ego2img_matches_devkit_projection(tiny):
    """Every GT centre in front of a camera projects to the devkit's pixel (boxes moved by the
    devkit through the camera's own ego pose), CAM_BACK's late pose included."""
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points
    nusc = tiny['nusc']
    checked = set()
    for rec in tiny['infos'][:4]:
        sample = nusc.get('sample', rec['token'])
        for cam in CAMERAS:
            _, boxes, intrinsic = nusc.get_sample_data(sample['data'][cam],
                                                       box_vis_level=BoxVisibility.NONE)
            for box, ego in zip(boxes, rec['gt_boxes']):  # both in sample['anns'] order
                if box.center[2] < 1.0:
                    continue
                want = view_points(box.center[:, None], intrinsic, normalize=True)[:2, 0]
                hom = rec['cams'][cam]['ego2img'] @ np.append(ego[:3], 1.0)
                np.testing.assert_allclose(hom[:2] / hom[2], want, atol=1e-6, err_msg=cam)
                via_lidar = rec['cams'][cam]['lidar2img'] @ (
                    np.linalg.inv(rec['lidar2ego']) @ np.append(ego[:3], 1.0))
                np.testing.assert_allclose(via_lidar[:2] / via_lidar[2], want, atol=1e-6)
                checked.add(cam)
    assert {'CAM_FRONT', 'CAM_BACK'} <= checked
    back = tiny['infos'][2]['cams']['CAM_BACK']
    assert not np.allclose(back['cam_ego2global'], tiny['infos'][2]['ego2global'])


def test_round_trip_is_exact(tiny, tmp_path):
    infos = build_infos(tiny['nusc'], verbose=False)
    path = save_info_cache(str(tmp_path / 'c.npz'), infos, tiny['root'], VERSION,
                           table_fingerprint(tiny['root'], VERSION))
    loaded, header = load_info_cache(path, tiny['root'], VERSION)
    assert header['version'] == VERSION and header['dataroot'] == os.path.realpath(tiny['root'])
    assert len(loaded) == len(infos)
    for a, b in zip(infos, loaded):
        assert sorted(a) == sorted(b)
        for key in a:
            if key == 'cams':
                for cam in a['cams']:
                    for k, v in a['cams'][cam].items():
                        np.testing.assert_array_equal(np.asarray(v), np.asarray(b['cams'][cam][k]))
            else:
                np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key]), err_msg=key)
    with np.load(path, allow_pickle=False) as npz:  # no object arrays anywhere
        assert all(npz[k].dtype != object for k in npz.files)


def test_refused_on_other_root_version_or_changed_tables(tiny, tmp_path):
    other = str(tmp_path / 'copy')
    shutil.copytree(tiny['root'], other)
    with pytest.raises(InfoCacheMismatch, match='built for dataroot'):
        load_info_cache(tiny['path'], other, VERSION)
    with pytest.raises(InfoCacheMismatch, match="built for version 'v1.0-mini', not 'v1.0-trainval'"):
        load_info_cache(tiny['path'], tiny['root'], 'v1.0-trainval')
    path = create_info_cache(other, VERSION, verbose=False)
    with open(os.path.join(other, VERSION, 'sample_annotation.json'), 'a') as f:
        f.write(' ')  # an edited table
    with pytest.raises(InfoCacheMismatch, match=r"stale.*\['sample_annotation'\].*create_data.py"):
        load_info_cache(path, other, VERSION)


def test_missing_tables_and_corrupt_cache(tiny, tmp_path):
    with pytest.raises(DataError, match=r'no nuScenes tables.*create_data.py synthetic --out'):
        create_info_cache(str(tmp_path), VERSION, verbose=False)
    broken = str(tmp_path / 'broken')
    shutil.copytree(tiny['root'], broken)
    os.remove(os.path.join(broken, VERSION, 'ego_pose.json'))
    with pytest.raises(DataError, match=r"lacks the nuScenes table\(s\) \['ego_pose.json'\]"):
        create_info_cache(broken, VERSION, verbose=False)
    bad = tmp_path / 'bad.npz'
    bad.write_bytes(b'PK garbage')
    with pytest.raises(DataError, match=r'bad\.npz is unreadable'):
        load_info_cache(str(bad))


def test_frames_without_annotations_get_empty_targets():
    """A test-split style scene (no annotations): empty but well-shaped trajectory arrays."""
    from bevstack.datasets.info_cache import _scene_trajectories
    recs = [dict(instance_tokens=[], frame_idx=i, _translation=np.zeros((0, 3)),
                 ego2global=np.eye(4)) for i in range(3)]
    _scene_trajectories(recs)
    assert recs[0]['gt_fut_traj'].shape == (0, 12, 2) and recs[2]['gt_past_mask'].shape == (0, 4)
