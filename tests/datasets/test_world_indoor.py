"""The indoor world (issue 26): devkit-readable tables, 9 classes, MID-360-like scans whose points lie on
the surfaces within 3 sigma, and true footprints that cover their instance's points in any frame."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from shapely import affinity
from shapely.geometry import MultiPoint, Polygon, box as shapely_box
from shapely.ops import unary_union

from bevstack.datasets.synthetic.indoor import FOOTPRINT_DIR, INDOOR_CLASSES, POINT_INSTANCE_DIR, generate_indoor_world
from bevstack.datasets.synthetic.indoor.generate import SIGMA, _scan
from bevstack.datasets.synthetic.indoor.layout import build_layout, sensor_poses

nuscenes = pytest.importorskip('nuscenes')
from nuscenes import NuScenes  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

VERSION = 'v1.0-mini'
_SPEC = importlib.util.spec_from_file_location('create_data', Path(__file__).parents[2] / 'tools' / 'create_data.py')
create_data = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(create_data)


@pytest.fixture(scope='module')
def indoor_root(tmp_path_factory):
    out = tmp_path_factory.mktemp('indoor')
    assert create_data.main(['synthetic', '--world', 'indoor', '--rooms', '2', '--scans-per-room', '2',
                             '--out', str(out), '--seed', '3']) == 0
    return out


def _surface_distance(kind, p, x):
    """|signed distance| of points x (N, 3) to the surface of one solid (ellipsoid: the usual first-order bound)."""
    if kind == 'box':
        c, s = np.cos(p[6]), np.sin(p[6])
        rel = x - p[:3]
        local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1)
        q = np.abs(local) - np.array([p[4], p[3], p[5]]) / 2
        return np.abs(np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0))
    if kind == 'cylinder':
        rel = x - p[:3]
        q = np.stack([np.hypot(rel[:, 0], rel[:, 1]) - p[3], np.abs(rel[:, 2]) - p[4] / 2], 1)
        return np.abs(np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0))
    if kind == 'sphere':
        return np.abs(np.linalg.norm(x - p[:3], axis=1) - p[3])
    if kind == 'capsule':
        a, ba = p[:3], p[3:6] - p[:3]
        t = np.clip(((x - a) @ ba) / (ba @ ba), 0, 1)
        return np.abs(np.linalg.norm(x - a - t[:, None] * ba, axis=1) - p[6])
    c, s = np.cos(p[6]), np.sin(p[6])
    rel = x - p[:3]
    local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], 1)
    k0 = np.linalg.norm(local / p[3:6], axis=1)
    k1 = np.linalg.norm(local / p[3:6] ** 2, axis=1)
    return np.abs(k0 * (k0 - 1) / k1)


def _global_points(cloud, pose):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    xyz = cloud[:, :3].astype(np.float64) + [0, 0, 0.45]
    return np.stack([pose[0] + c * xyz[:, 0] - s * xyz[:, 1], pose[1] + s * xyz[:, 0] + c * xyz[:, 1], xyz[:, 2]], 1)


def test_ray_cast_points_lie_on_the_surfaces_within_3_sigma():
    rng = np.random.default_rng(0)
    layout = build_layout(rng)
    scene = layout.scene()
    pose = sensor_poses(rng, layout, 1)[0]
    cloud, inst = _scan(layout, scene, pose, 0, rng, 4000, SIGMA)
    pts = _global_points(cloud, pose)
    dist = np.full(len(pts), np.inf)
    for solids_kind, solids in scene.solids.items():
        for p, i in zip(solids.params, solids.instance):
            sel = inst == i  # floor and ceiling are instance 0
            dist[sel] = np.minimum(dist[sel], _surface_distance(solids_kind, p, pts[sel]))
    assert len(pts) == 4000 and (inst > 0).mean() > 0.2  # closed room: every ray returns; objects seen
    assert dist.max() <= 3 * SIGMA + 1e-6
    assert dist.mean() > 0.4 * SIGMA  # the range noise is there (|N(0, s)| has mean 0.8 s)


def test_devkit_loads_the_indoor_tables(indoor_root):
    nusc = NuScenes(VERSION, str(indoor_root), verbose=False)
    assert len(nusc.scene) == 2 and len(nusc.sample) == 4
    assert [c['name'] for c in nusc.category] == list(INDOOR_CLASSES)
    names = {a['category_name'] for a in nusc.sample_annotation}
    assert {'wall', 'door', 'table', 'chair'} <= names
    sample = nusc.sample[0]
    assert set(sample['data']) == {'LIDAR_TOP'}
    path, boxes, _ = nusc.get_sample_data(sample['data']['LIDAR_TOP'])
    cloud = np.fromfile(path, dtype=np.float32).reshape(-1, 5)
    inst = np.fromfile(indoor_root / POINT_INSTANCE_DIR / (Path(path).stem + '.bin'), dtype=np.uint16)
    assert len(cloud) == 20000 and len(inst) == len(cloud)
    assert len(boxes) == len(sample['anns']) > 10
    fp = list((indoor_root / FOOTPRINT_DIR).glob('*.json'))
    assert {f.stem for f in fp} == {i['token'] for i in nusc.instance}


def _to_lidar_frame(geom, nusc, sd_token):
    """A global-frame shapely geometry in the LIDAR_TOP frame of a sample_data (yaw-only rig)."""
    sd = nusc.get('sample_data', sd_token)
    ego = nusc.get('ego_pose', sd['ego_pose_token'])
    cal = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
    yaw = (Quaternion(ego['rotation']) * Quaternion(cal['rotation'])).yaw_pitch_roll[0]
    origin = np.array(ego['translation'][:2]) + Quaternion(ego['rotation']).rotate(cal['translation'])[:2]
    moved = affinity.translate(geom, -origin[0], -origin[1])
    return affinity.rotate(moved, -yaw, origin=(0, 0), use_radians=True)


def test_rotated_footprints_cover_their_points_and_lie_in_their_boxes(indoor_root):
    nusc = NuScenes(VERSION, str(indoor_root), verbose=False)
    docs = {f.stem: json.loads(f.read_text()) for f in (indoor_root / FOOTPRINT_DIR).glob('*.json')}
    checked = 0
    for sample in nusc.sample:
        sd_token = sample['data']['LIDAR_TOP']
        path, boxes, _ = nusc.get_sample_data(sd_token)
        cloud = np.fromfile(path, dtype=np.float32).reshape(-1, 5)
        inst = np.fromfile(indoor_root / POINT_INSTANCE_DIR / (Path(path).stem + '.bin'), dtype=np.uint16)
        for ann_token, box in zip(sample['anns'], boxes):
            doc = docs[nusc.get('sample_annotation', ann_token)['instance_token']]
            fp = _to_lidar_frame(unary_union([Polygon(r) for r in doc['polygons']]), nusc, sd_token)
            rect = Polygon(box.bottom_corners()[:2].T)
            assert fp.difference(rect.buffer(1e-4)).area < 1e-8  # the tight box holds the footprint
            pts = cloud[inst == doc['id'], :2]
            if len(pts):
                assert fp.buffer(3 * SIGMA + 2e-3).contains(MultiPoint(pts.tolist()))
                checked += 1
    assert checked > 20


def test_irregular_footprints_differ_from_their_boxes():
    layout = build_layout(np.random.default_rng(1))
    ratios = {}
    for obj in layout.objects:
        rect = affinity.rotate(shapely_box(-obj.box[4] / 2, -obj.box[3] / 2, obj.box[4] / 2, obj.box[3] / 2),
                               obj.box[6], origin=(0, 0), use_radians=True)
        ratios.setdefault(INDOOR_CLASSES[obj.cls], []).append(obj.footprint.area / rect.area)
    assert min(ratios['wall']) == pytest.approx(1.0)
    assert min(r for c in ('person', 'misc', 'chair', 'table') for r in ratios.get(c, [1])) < 0.95


def test_bad_scan_count_is_named(tmp_path):
    with pytest.raises(ValueError, match='scans-per-room'):
        generate_indoor_world(tmp_path, scenes=1, samples_per_scene=0, progress=False)


def test_too_small_rooms_are_named():
    with pytest.raises(ValueError, match='room_size'):
        build_layout(np.random.default_rng(0), room_size=(0.7, 0.7))
    with pytest.raises(RuntimeError, match='no free floor'):
        sensor_poses(np.random.default_rng(0), build_layout(np.random.default_rng(0), room_size=(2.5, 2.0)), 1)
