"""The off-road world: nuScenes tables the devkit loads, stereo pair, GT depth, drivability labels."""
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from bevstack.datasets.synthetic.core.images import read_depth_png
from bevstack.datasets.synthetic.offroad import generate_offroad_world
from bevstack.datasets.synthetic.offroad.terrain import BACKGROUND, ROAD, build_terrain

nuscenes = pytest.importorskip('nuscenes')
from nuscenes import NuScenes  # noqa: E402
from pyquaternion import Quaternion  # noqa: E402

VERSION = 'v1.0-mini'


@pytest.fixture(scope='module')
def offroad_root(tmp_path_factory):
    return generate_offroad_world(tmp_path_factory.mktemp('offroad'), version=VERSION, scenes=2, samples_per_scene=2,
                                  image_size=(96, 64), seed=0, stereo=True, baseline=0.2, progress=False, workers=1)


def test_devkit_loads_the_stereo_pair_and_lidar(offroad_root):
    nusc = NuScenes(VERSION, str(offroad_root), verbose=False)
    assert len(nusc.scene) == 2 and len(nusc.sample) == 4 and len(nusc.sample_annotation) == 0
    sample = nusc.sample[0]
    assert set(sample['data']) == {'LIDAR_TOP', 'CAM_STEREO_LEFT', 'CAM_STEREO_RIGHT'}
    cal = {ch: nusc.get('calibrated_sensor', nusc.get('sample_data', sample['data'][ch])['calibrated_sensor_token'])
           for ch in ('CAM_STEREO_LEFT', 'CAM_STEREO_RIGHT')}
    left, right = (np.array(cal[ch]['translation']) for ch in cal)
    assert np.linalg.norm(right - left) == pytest.approx(0.2)
    assert cal['CAM_STEREO_LEFT']['camera_intrinsic'] == cal['CAM_STEREO_RIGHT']['camera_intrinsic']
    for ch in sample['data']:
        path, _, _ = nusc.get_sample_data(sample['data'][ch])
        assert Path(path).is_file()
    pts = np.fromfile(nusc.get_sample_data_path(sample['data']['LIDAR_TOP']), dtype=np.float32).reshape(-1, 5)
    assert len(pts) > 2000  # the rays below the horizon (-7..0 deg) and those on trees return


def test_left_depth_back_projects_onto_the_road_surface(offroad_root):
    """Road pixels of the label PNG, lifted with the depth PNG and the devkit's poses, lie on the
    terrain: their global z follows the ego's height (gentle relief) and the labels are valid."""
    nusc = NuScenes(VERSION, str(offroad_root), verbose=False)
    meta = json.loads((Path(offroad_root) / 'synthetic_world.json').read_text())
    assert set(meta['subsets']) == {'flat', 'nondrivable'}
    assert sum(meta['class_balance'].values()) == pytest.approx(1.0)
    for sample in nusc.sample:
        sd = nusc.get('sample_data', sample['data']['CAM_STEREO_LEFT'])
        stem = Path(sd['filename']).stem
        depth = read_depth_png(Path(offroad_root) / 'depth' / 'CAM_STEREO_LEFT' / f'{stem}.png')
        label = cv2.imread(str(Path(offroad_root) / 'label' / 'CAM_STEREO_LEFT' / f'{stem}.png'), cv2.IMREAD_UNCHANGED)
        assert depth.shape == label.shape == (sd['height'], sd['width'])
        assert set(np.unique(label)) <= {0, 1, 2, 255} and (label == ROAD).any() and (label == 2).any()
        cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
        pose = nusc.get('ego_pose', sd['ego_pose_token'])
        v, u = np.nonzero((label == ROAD) & (depth > 0))
        cam = np.linalg.inv(np.array(cs['camera_intrinsic'])) @ np.stack([u + 0.5, v + 0.5, np.ones_like(u)]) * depth[v, u]
        ego = Quaternion(cs['rotation']).rotation_matrix @ cam + np.array(cs['translation'])[:, None]
        world = Quaternion(pose['rotation']).rotation_matrix @ ego + np.array(pose['translation'])[:, None]
        assert np.abs(world[2] - pose['translation'][2]).max() < 0.5  # the track is near the ego's height
        assert np.abs(ego[2]).max() < 0.5


def test_flat_and_nondrivable_terrains():
    flat = build_terrain(np.random.default_rng(0), 20.0, flat=True)
    rough = build_terrain(np.random.default_rng(0), 20.0, flat=False)
    assert flat.patches == [] and len(rough.patches) > 0
    road_mat = rough.field.material[rough.label == ROAD][0]
    # road-textured but non-drivable: the road material on background nodes, raised above the relief
    patch = (rough.field.material == road_mat) & (rough.label == BACKGROUND)
    assert patch.sum() > 1000
    assert not ((flat.field.material == road_mat) & (flat.label == BACKGROUND)).any()
    relief = rough.field.heights - flat.field.heights  # same seed, same relief: the difference is the patches
    assert relief[patch].max() > 0.25 and np.abs(relief[~patch]).max() < 0.05


def test_sgbm_recovers_road_depth_from_the_rendered_pair():
    """The texture lives in world coordinates, so a matcher finds the road in both views:
    StereoSGBM's median depth error on road pixels stays under 5 %."""
    from bevstack.datasets.synthetic.core.render import render_view
    from bevstack.datasets.synthetic.core.rig import stereo_rig
    from bevstack.datasets.synthetic.offroad.generate import STEREO_MOUNT
    from bevstack.datasets.synthetic.offroad.terrain import PALETTE
    from bevstack.geometry import make_transform, yaw_to_quat
    terrain = build_terrain(np.random.default_rng(3), 10.0, flat=True)
    x = 2.0
    y, yaw = terrain.track.centre(x), terrain.track.heading(x)
    ego = make_transform([x, y, terrain.field.height(x, y)], yaw_to_quat(yaw))
    size, baseline = (192, 144), 0.12
    rig = stereo_rig(size, baseline=baseline, **STEREO_MOUNT)
    sun = np.array([0.4, 0.2, 0.9]) / np.linalg.norm([0.4, 0.2, 0.9])
    views = [render_view(terrain.scene, ego @ cal['cam2ego'], cal['intrinsic'], size, PALETTE, sun,
                         np.random.default_rng(k), gain=1.0) for k, cal in enumerate(rig.values())]
    gray = [cv2.cvtColor(v['rgb'], cv2.COLOR_RGB2GRAY) for v in views]
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=32, blockSize=5, P1=200, P2=800, uniquenessRatio=5)
    disp = sgbm.compute(gray[0], gray[1]).astype(np.float32) / 16
    f = rig['CAM_STEREO_LEFT']['intrinsic'][0, 0]
    depth = views[0]['depth']
    cam2global = ego @ rig['CAM_STEREO_LEFT']['cam2ego']
    v, u = np.nonzero(views[0]['hit'] & (views[0]['instance'] == 0))
    rays = np.stack([(u + 0.5 - size[0] / 2) / f, (v + 0.5 - size[1] / 2) / f, np.ones(len(u))], 1)
    pts = cam2global[:3, 3] + (rays * depth[v, u, None]) @ cam2global[:3, :3].T
    road = terrain.field.lookup(terrain.label, pts[:, 0], pts[:, 1]) == ROAD
    v, u = v[road], u[road]
    ok = disp[v, u] > 1.0
    assert ok.mean() > 0.8 and ok.sum() > 500
    rel = np.abs(f * baseline / disp[v, u][ok] - depth[v, u][ok]) / depth[v, u][ok]
    assert np.median(rel) < 0.05


def _rendered_frames(terrain, xs, size=(128, 96), sun_elevation=0.55):
    """Left-camera frames (rgb, label, semantic, depth, intrinsic) at track positions `xs`, rendered
    the way generate_offroad_world renders them."""
    from bevstack.datasets.synthetic.core.render import render_view
    from bevstack.datasets.synthetic.core.rig import stereo_rig
    from bevstack.datasets.synthetic.offroad.generate import STEREO_MOUNT, _labels
    from bevstack.datasets.synthetic.offroad.terrain import PALETTE
    from bevstack.geometry import make_transform, yaw_to_quat
    cal = stereo_rig(size, baseline=0.12, **STEREO_MOUNT)['CAM_STEREO_LEFT']
    sun = np.array([0.3 * np.cos(sun_elevation), -np.cos(sun_elevation), np.sin(sun_elevation)])
    sun /= np.linalg.norm(sun)
    frames = []
    for k, x in enumerate(xs):
        y, yaw = terrain.track.centre(x), terrain.track.heading(x)
        cam2global = make_transform([x, y, terrain.field.height(x, y)], yaw_to_quat(yaw)) @ cal['cam2ego']
        view = render_view(terrain.scene, cam2global, cal['intrinsic'], size, PALETTE, sun,
                           np.random.default_rng(k), gain=1.0)
        frames.append(dict(rgb=view['rgb'], label=_labels(terrain, view, cam2global, cal['intrinsic'], size),
                           semantic=view['semantic'], depth=view['depth'].astype(np.float64),
                           intrinsic=cal['intrinsic']))
    return frames


def test_non_drivable_patches_look_like_the_road_beside_them_but_leave_its_plane():
    """Issue 25: the road-textured mounds, steps and banks differ from the nearby road in geometry
    only.  Over rendered frames of a non-drivable scene, patch pixels (road material, labelled
    background) against road pixels within 5 % of the image width: per-channel means within 3 grey
    levels, per-channel standard deviations and the mean |Laplacian| within 15 % (the world's
    texture lives on the surface, so slopes seen more frontally keep a small shape-from-texture
    difference), while the patch pixels lie > 0.15 m (median) off the road pixels' plane.  The
    world before this check had patches 6-9 levels darker (Lambert shading of their slopes), R std
    +22 % and texture -22 %."""
    from bevstack.benchmarks.drivable_appearance import appearance_gap
    terrain = build_terrain(np.random.default_rng(5), 4.0, flat=False)
    gap = appearance_gap(_rendered_frames(terrain, xs=(2.0, 4.0, 6.0)))
    assert gap['frames'] >= 2 and gap['patch_pixels'] > 1000, gap
    assert max(gap['abs_mean_diff_rgb']) < 3.0, gap
    assert max(abs(v) for v in gap['std_rel_diff_rgb']) < 0.15, gap
    assert abs(gap['texture_rel_diff']) < 0.15, gap
    assert gap['patch_plane_distance_m'] > 0.15, gap


def test_wide_spots_are_flat_road_in_both_subsets():
    """Flat road-textured footprints (wide spots) are road in flat and non-drivable scenes alike, so
    a bulge of road texture is no hint of a patch; the margin band wraps around them."""
    flat = build_terrain(np.random.default_rng(0), 20.0, flat=True)
    rough = build_terrain(np.random.default_rng(0), 20.0, flat=False)
    xs = flat.field.x0 + np.arange(flat.label.shape[0]) * flat.field.res
    ys = flat.field.y0 + np.arange(flat.label.shape[1]) * flat.field.res
    lateral = np.abs(ys[None, :] - flat.track.centre(xs)[:, None])
    beyond = lateral > flat.track.half_width + 0.3  # clearly outside the road band
    assert ((flat.label == ROAD) & beyond).sum() > 500  # wide spots
    patch = (rough.field.material == rough.field.material[rough.label == ROAD][0]) & (rough.label == BACKGROUND)
    wide = (flat.label == ROAD) & beyond & ~patch  # a relief patch wins where it overlaps a wide spot
    assert (rough.label[wide] == ROAD).all()
    np.testing.assert_array_equal(rough.field.shade_heights, flat.field.heights)  # shading ignores the relief
    assert flat.field.shade_heights is None
