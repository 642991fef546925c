"""Post-processors of issue 25 (section 7): RANSAC plane, depth-based mound rejection, drivable
contour + B-spline, StereoDepth on a rendered pair, and their bad-input errors."""
import cv2
import numpy as np
import pytest
from shapely.geometry import LinearRing, Point

from bevstack.postprocess import DepthPlaneRejection, DrivableContour, StereoDepth, fit_plane_ransac
from bevstack.postprocess.plane_rejection import svd_plane

K = np.array([[160.0, 0.0, 160.0], [0.0, 160.0, 120.0], [0.0, 0.0, 1.0]])


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_ransac_recovers_a_noisy_plane_with_outliers():
    rng = np.random.default_rng(7)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    offset = 1.3
    pts = rng.uniform(-5, 5, (5000, 3))
    pts -= (pts @ normal + offset)[:, None] * normal
    pts += rng.normal(0, 0.01, pts.shape)
    outlier = rng.random(5000) < 0.3
    pts[outlier] += rng.uniform(-2, 2, (outlier.sum(), 3))
    fit = fit_plane_ransac(pts, d_threshold=0.03, i_max=500, seed=0)
    assert fit['found']
    n, d = fit['normal'], fit['offset']
    if n @ normal < 0:
        n, d = -n, -d
    assert _angle_deg(n, normal) < 1.0 and abs(d - offset) < 0.01
    true_in = np.abs(pts @ normal + offset) <= 0.03
    tp = (fit['inliers'] & true_in).sum()
    f1 = 2 * tp / (fit['inliers'].sum() + true_in.sum())
    assert f1 >= 0.98
    ref_n, _, _ = svd_plane(pts[~outlier])
    assert _angle_deg(n, ref_n) < 0.5
    again = fit_plane_ransac(pts, d_threshold=0.03, i_max=500, seed=0)  # seeded
    assert np.array_equal(again['normal'], fit['normal'])


def test_collinear_points_give_no_plane():
    line = np.outer(np.linspace(0, 5, 200), [1.0, 0.2, 3.0]) + [0.0, 1.2, 0.0]
    assert fit_plane_ransac(line, 0.05, 100)['found'] is False


def _ground_depth(mound_height=0.2, size=(320, 240)):
    """Depth of a flat ground 1.2 m below the camera (y down), with a road-textured box mound
    (top face ``mound_height`` up) over x in [-0.6, 0.6], z in [4, 5.5] m."""
    w, h = size
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    with np.errstate(divide='ignore'):
        t_ground = np.where(ray[..., 1] > 0, 1.2 / ray[..., 1], 0.0)
        t_top = np.where(ray[..., 1] > 0, (1.2 - mound_height) / ray[..., 1], 0.0)
    top = t_top[..., None] * ray
    on_mound = (np.abs(top[..., 0]) < 0.6) & (top[..., 2] > 4) & (top[..., 2] < 5.5) & (t_top > 0)
    depth = np.where(on_mound, t_top, t_ground)  # z-depth equals t (ray z = 1)
    depth[depth > 40] = 0.0
    return depth.astype(np.float32), on_mound


def test_a_20cm_road_mound_is_rejected_and_flat_road_kept():
    depth, mound = _ground_depth(0.2)
    labels = np.where(depth > 0, 1, 0).astype(np.uint8)
    labels[(depth > 0) & (np.arange(320)[None] < 40)] = 2  # a semi-road margin band
    rej = DepthPlaneRejection(d_threshold=0.05, n_points=100, i_max=200, h_threshold=0.1, pixel_stride=4, seed=0)
    out = rej(labels, depth, K)
    assert out['plane_found'] and mound.sum() > 200
    assert (out['labels'][mound] == 0).mean() > 0.99
    flat = (labels > 0) & ~mound
    assert (out['labels'][flat] == labels[flat]).mean() > 0.999
    depth_flat, _ = _ground_depth(0.0)
    kept = rej(np.where(depth_flat > 0, 1, 0).astype(np.uint8), depth_flat, K)
    assert kept['plane_found'] and kept['n_rejected'] == 0


def test_rejection_bad_input_and_degenerate_cases():
    depth, _ = _ground_depth(0.0)
    rej = DepthPlaneRejection(n_points=100)
    with pytest.raises(ValueError, match=r'depth \(240, 320\) and labels \(120, 160\).*sample s1'):
        rej(np.zeros((120, 160), np.uint8), depth, K, sample='s1')
    with pytest.raises(ValueError, match='intrinsics are missing'):
        rej(np.ones((240, 320), np.uint8), depth, None)
    few = np.zeros((240, 320), np.uint8)
    few[200, 100:103] = 1
    out = rej(few, depth, K)
    assert out['plane_found'] is False and np.array_equal(out['labels'], few)
    bad = depth.copy()
    bad[200:, :] = np.nan
    bad[190:200, :] = -1.0
    out = rej(np.ones((240, 320), np.uint8), bad, K)
    assert out['n_invalid_depth'] == (~(np.isfinite(bad) & (bad > 0))).sum()


def test_contour_of_a_rectangle_with_a_square_hole():
    mask = np.zeros((240, 340), bool)
    mask[20:220, 20:320] = True
    mask[100:150, 150:200] = False
    dc = DrivableContour(eps_frac=0.01, n_samples=100)
    out = dc(mask)
    assert len(out['polygon']) == 4 and len(out['obstacles']) == 1
    assert out['region'].area == pytest.approx(mask.sum(), rel=0.02)
    ring = LinearRing(out['polygon'])
    assert max(ring.distance(Point(p)) for p in out['contour']) <= out['epsilon'] + 1e-9
    assert np.abs(out['spline'][0] - out['spline'][-1]).max() < 1e-6
    # with a ground plane 1.2 m below the camera the spline is in metres
    low = np.zeros_like(mask)
    low[140:235] = mask[20:115]  # below the horizon (row 120): every vertex hits the ground
    grounded = dc(low, K, normal=np.array([0.0, -1.0, 0.0]), offset=1.2)
    assert grounded['ground'] is not None and np.abs(grounded['spline'][0] - grounded['spline'][-1]).max() < 1e-6
    assert grounded['ground'][:, 0].min() > 0  # in front of the camera


def test_contour_degenerate_inputs():
    dc = DrivableContour()
    empty = dc(np.zeros((50, 60), bool))
    assert empty['region'].is_empty and empty['spline'] is None and len(empty['polygon']) == 0
    line = np.zeros((50, 60), bool)
    line[10, 10:13] = True
    out = dc(line)
    assert len(out['polygon']) >= 1 and out['spline'] is None and out['spline_skipped']


def test_stereo_depth_on_a_rendered_pair():
    """StereoDepth (SGBM, Z = f B / d) on the off-road world's rendered pair: median error < 5 %
    on textured road (the same scene as tests/datasets/test_world_offroad.py)."""
    from bevstack.datasets.synthetic.core.render import render_view
    from bevstack.datasets.synthetic.core.rig import stereo_rig
    from bevstack.datasets.synthetic.offroad.generate import STEREO_MOUNT
    from bevstack.datasets.synthetic.offroad.terrain import PALETTE, ROAD, build_terrain
    from bevstack.geometry import make_transform, yaw_to_quat
    terrain = build_terrain(np.random.default_rng(3), 10.0, flat=True)
    x = 2.0
    ego = make_transform([x, terrain.track.centre(x), terrain.field.height(x, terrain.track.centre(x))],
                         yaw_to_quat(terrain.track.heading(x)))
    size, baseline = (192, 144), 0.12
    rig = stereo_rig(size, baseline=baseline, **STEREO_MOUNT)
    sun = np.array([0.4, 0.2, 0.9]) / np.linalg.norm([0.4, 0.2, 0.9])
    views = [render_view(terrain.scene, ego @ cal['cam2ego'], cal['intrinsic'], size, PALETTE, sun,
                         np.random.default_rng(k), gain=1.0) for k, cal in enumerate(rig.values())]
    k_left = rig['CAM_STEREO_LEFT']['intrinsic']
    depth = StereoDepth(num_disparities=32, block_size=5)(views[0]['rgb'], views[1]['rgb'], k_left, baseline)
    gt = views[0]['depth']
    cam2global = ego @ rig['CAM_STEREO_LEFT']['cam2ego']
    v, u = np.nonzero(views[0]['hit'] & (views[0]['instance'] == 0))
    f = k_left[0, 0]
    rays = np.stack([(u + 0.5 - size[0] / 2) / f, (v + 0.5 - size[1] / 2) / f, np.ones(len(u))], 1)
    pts = cam2global[:3, 3] + (rays * gt[v, u, None]) @ cam2global[:3, :3].T
    road = terrain.field.lookup(terrain.label, pts[:, 0], pts[:, 1]) == ROAD
    v, u = v[road], u[road]
    ok = depth[v, u] > 0
    assert ok.mean() > 0.8
    assert np.median(np.abs(depth[v, u][ok] - gt[v, u][ok]) / gt[v, u][ok]) < 0.05
    with pytest.raises(ValueError, match='baseline is missing'):
        StereoDepth()(views[0]['rgb'], views[1]['rgb'], k_left, None)
    with pytest.raises(ValueError, match='intrinsics are missing'):
        StereoDepth()(views[0]['rgb'], views[1]['rgb'], None, 0.12)
    assert cv2 is not None
