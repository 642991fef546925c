"""The shared rendering core: analytic primitive hits, terrain, images, rigs, LiDAR patterns."""
import numpy as np
import pytest

from bevstack.datasets.synthetic.core import primitives as P
from bevstack.datasets.synthetic.core.camera import pixel_rays
from bevstack.datasets.synthetic.core.heightfield import HeightField, ramp_heights
from bevstack.datasets.synthetic.core.images import depth_to_mm, read_depth_png, write_png
from bevstack.datasets.synthetic.core.lidar_patterns import cast_points, mid360_pattern
from bevstack.datasets.synthetic.core.render import render_view
from bevstack.datasets.synthetic.core.rig import robot_rig, stereo_rig
from bevstack.datasets.synthetic.core.scene import Scene, cast

RNG = np.random.default_rng(0)


def _rays(n=400, origin=(0.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), spread=2.5):
    """Rays of non-unit length aimed at random points around `target` (about half hit)."""
    aim = np.asarray(target) + RNG.uniform(-spread, spread, (n, 3))
    d = (aim - np.asarray(origin)) * RNG.uniform(0.2, 2.0, (n, 1))
    return np.asarray(origin, dtype=np.float64), d


def _first_hit_on_surface(t, origin, d, implicit):
    """Hits lie on the surface (implicit ~ 0), and a point a bit before each hit is outside."""
    hit = np.isfinite(t)
    p = origin + t[hit, None] * d[hit]
    before = origin + (t[hit, None] * 0.999) * d[hit]
    return hit, np.abs(implicit(p)), implicit(before)


def test_sphere_hit_matches_closed_form():
    o = np.array([0.0, -5.0, 1.0])
    d = np.array([[0.0, 2.0, 0.0], [0.0, 1.0, 1.0]])  # straight at the centre, and a miss
    t = P.hit_sphere(o, d, np.array([[0.0, 0.0, 1.0, 1.5]]))
    assert t[0] == pytest.approx((5.0 - 1.5) / 2)
    assert np.isinf(t[1])


@pytest.mark.parametrize('kind', ['ellipsoid', 'cylinder', 'capsule'])
def test_primitive_hits_lie_on_the_analytic_surface(kind):
    origin, d = _rays(2000, origin=(0.3, -6.0, 0.7), target=(0.3, 0.2, 0.5))
    params = {'ellipsoid': [0.5, 0.2, 0.4, 2.0, 1.0, 0.6, 0.7], 'cylinder': [0.5, 0.2, 0.4, 1.1, 1.6, 0.0],
              'capsule': [-0.5, 0.0, 0.0, 1.0, 0.5, 1.2, 0.6]}[kind]
    params = np.asarray([params])
    x0, p = params[0], params

    def implicit(q):
        if kind == 'ellipsoid':
            c, s = np.cos(x0[6]), np.sin(x0[6])
            r = q - x0[:3]
            loc = np.stack([c * r[:, 0] + s * r[:, 1], -s * r[:, 0] + c * r[:, 1], r[:, 2]], 1) / x0[3:6]
            return (loc ** 2).sum(1) - 1
        if kind == 'cylinder':
            r = q - x0[:3]
            return np.maximum(np.hypot(r[:, 0], r[:, 1]) - x0[3], np.abs(r[:, 2]) - x0[4] / 2)
        a, b = x0[:3], x0[3:6]
        s = np.clip(((q - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
        return np.linalg.norm(q - (a + s[:, None] * (b - a)), axis=1) - x0[6]

    t = P.HIT[kind](origin, d, p)  # (1, k) params broadcast against the (P, 3) rays
    hit, on, before = _first_hit_on_surface(t, origin, d, implicit)
    assert hit.sum() > 50
    assert on.max() < 1e-6
    assert (before > 0).all()
    # rays that miss pass outside: sample their points densely
    miss = ~hit
    ts = np.linspace(0, 20, 400)
    q = origin + ts[None, :, None] * d[miss][:, None, :]
    assert (implicit(q.reshape(-1, 3)) > -1e-9).all()
    n = P.normals(kind, np.repeat(p, hit.sum(), 0), origin + t[hit, None] * d[hit])
    assert np.allclose(np.linalg.norm(n, axis=1), 1)
    assert ((n * d[hit]).sum(1) < 1e-9).all()  # outward normals face the incoming ray


def test_cast_picks_the_nearest_solid_with_its_ids():
    scene = Scene()
    scene.add('sphere', [[5.0, 0, 0, 1.0]], 3, 7)
    scene.add('box', [[3.0, 0, 0, 1.0, 1.0, 1.0, 0.3]], 4, 8)
    scene.add('cylinder', [[0, 5.0, 0, 0.5, 2.0, 0.0]], 5, 9)
    hits = cast(scene, np.zeros(3), np.array([[1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]]))
    assert hits.semantic.tolist() == [4, 5, 0] and hits.instance.tolist() == [8, 9, 0]
    assert hits.t[1] == pytest.approx(4.5)
    assert hits.kind.tolist() == [1, 4, -1]


def _flat_camera(h=0.6, size=(64, 48)):
    cal = robot_rig(size, height=h)['CAM_FRONT']
    cam2global = cal['cam2ego'].copy()
    return cal, cam2global


def test_flat_field_back_projects_to_minus_camera_height():
    h = 0.6
    field = HeightField(-20.0, -20.0, 0.1, np.zeros((401, 401)), np.ones((401, 401), np.uint8))
    cal, cam2global = _flat_camera(h)
    size = (64, 48)
    rays = pixel_rays(cal['intrinsic'], *size)
    t = field.intersect(cam2global[:3, 3], rays @ cam2global[:3, :3].T, max_t=60.0)
    ok = np.isfinite(t)
    assert ok.sum() > 600
    pts_cam = rays[ok] * t[ok, None]  # camera frame, z = depth
    # camera y points down: the ground is at y = +h in the camera frame, z = -h in the sensor-level ego frame
    ego = pts_cam @ cal['cam2ego'][:3, :3].T
    assert np.abs(ego[:, 2] - (-h)).max() < 1e-3


def test_ramp_slope_is_recovered():
    res, slope = 0.1, 0.25
    heights = ramp_heights(301, 201, res, slope, axis=0, start=5.0)
    field = HeightField(0.0, -10.0, res, heights, np.ones(heights.shape, np.uint8))
    o = np.array([2.0, 0.0, 4.0])
    d = np.stack([np.linspace(0.3, 1.0, 50), np.linspace(-0.2, 0.2, 50), -np.ones(50) * 0.4], 1)
    t = field.intersect(o, d, max_t=100.0)
    p = o + t[:, None] * d
    on_ramp = p[:, 0] > 6.0
    fit = np.polyfit(p[on_ramp, 0], p[on_ramp, 2], 1)
    assert fit[0] == pytest.approx(slope, abs=1e-3)
    assert np.abs(p[:, 2] - field.height(p[:, 0], p[:, 1])).max() < 1e-3


def test_depth_png_round_trip_in_mm(tmp_path):
    depth = RNG.uniform(0.2, 60.0, (12, 20)).astype(np.float32)
    depth[0, :3] = 0.0
    path = write_png(tmp_path / 'd.png', depth_to_mm(depth))
    back = read_depth_png(path)
    assert back.dtype == np.float32 and (back[0, :3] == 0).all()
    assert np.abs(back - depth).max() < 1e-3 + 1e-6
    with pytest.raises(FileNotFoundError, match='missing.png'):
        read_depth_png(tmp_path / 'missing.png')


def test_stereo_disparity_on_a_plane_equals_f_b_over_z():
    size, baseline, z = (160, 96), 0.12, 3.0
    rig = stereo_rig(size, baseline=baseline, pitch_deg=0.0)
    left, right = rig['CAM_STEREO_LEFT'], rig['CAM_STEREO_RIGHT']
    assert np.allclose(left['intrinsic'], right['intrinsic'])
    assert np.linalg.norm(right['translation'] - left['translation']) == pytest.approx(baseline)
    scene = Scene()  # a wall facing the cameras at depth z with a pole in front of it
    wall_x = left['translation'][0] + z
    scene.add('box', [[wall_x + 0.05, 0.0, 0.8, 20.0, 0.1, 10.0, 0.0]], 1, 1)
    scene.add('box', [[wall_x - 0.5, 0.0, 0.8, 0.1, 0.05, 10.0, 0.0]], 2, 2)
    palette = np.full((256, 3), 128.0)
    sun = np.array([0.0, 0.0, 1.0])
    out = {ch: render_view(scene, cal['cam2ego'], cal['intrinsic'], size, palette, sun)
           for ch, cal in rig.items()}
    d_left, d_right = out['CAM_STEREO_LEFT']['depth'], out['CAM_STEREO_RIGHT']['depth']
    wall_l, wall_r = (out[ch]['instance'] == 1 for ch in rig)
    assert np.allclose(d_left[wall_l], z, atol=1e-4) and np.allclose(d_right[wall_r], z, atol=1e-4)
    f = left['intrinsic'][0, 0]
    z_pole = z - 0.5 - 0.025
    cols = [np.nonzero((out[ch]['instance'] == 2).any(0))[0] for ch in rig]
    disparity = cols[0].mean() - cols[1].mean()
    assert disparity == pytest.approx(f * baseline / z_pole, abs=1.0)
    rows = [np.nonzero((out[ch]['instance'] == 2).any(1))[0] for ch in rig]
    assert rows[0].tolist() == rows[1].tolist()  # rectified: same rows


def test_robot_rig_four_cameras_90deg():
    rig = robot_rig((64, 48))
    assert list(rig) == ['CAM_FRONT', 'CAM_LEFT', 'CAM_BACK', 'CAM_RIGHT']
    for yaw, cal in zip((0, 90, 180, 270), rig.values()):
        forward = cal['cam2ego'][:3, 2]
        assert np.allclose(forward, [np.cos(np.deg2rad(yaw)), np.sin(np.deg2rad(yaw)), 0], atol=1e-9)
        assert cal['intrinsic'][0, 0] == pytest.approx(32.0)
        assert cal['translation'][2] == pytest.approx(0.6)


def test_mid360_points_lie_on_surfaces_within_three_sigma():
    dirs, _ = mid360_pattern(0)
    el = np.rad2deg(np.arcsin(dirs[:, 2]))
    assert len(dirs) == 20000 and el.min() >= -7.0 and el.max() <= 52.0
    assert not np.isclose(mid360_pattern(1)[0][:100], dirs[:100]).all()  # non-repetitive
    field = HeightField(-50.0, -50.0, 0.25, np.zeros((401, 401)), np.ones((401, 401), np.uint8))
    scene = Scene(terrain=field)
    scene.add('sphere', [[3.0, 1.0, 1.0, 0.8]], 5, 3)
    scene.add('capsule', [[-2.0, -2.0, 0.5, -2.0, 2.0, 2.0, 0.4]], 6, 4)
    sensor2global = np.eye(4)
    sensor2global[2, 3] = 1.2
    sigma = 0.02
    pts, sem, inst, kept = cast_points(scene, sensor2global, dirs, np.random.default_rng(1), sigma=sigma)
    g = pts + sensor2global[:3, 3]
    dist = np.where(sem == 1, np.abs(g[:, 2]), 0.0)
    dist = np.where(inst == 3, np.abs(np.linalg.norm(g - [3.0, 1.0, 1.0], axis=1) - 0.8), dist)
    a, b = np.array([-2.0, -2.0, 0.5]), np.array([-2.0, 2.0, 2.0])
    s = np.clip(((g - a) @ (b - a)) / ((b - a) @ (b - a)), 0, 1)
    cap = np.abs(np.linalg.norm(g - (a + s[:, None] * (b - a)), axis=1) - 0.4)
    dist = np.where(inst == 4, cap, dist)
    assert (inst == 3).sum() > 50 and (inst == 4).sum() > 50 and (sem == 1).sum() > 1000
    assert dist.max() <= 3 * sigma + 1e-6
    ground = sem == 1  # range error along the ray on the ground plane is the noise itself
    range_err = np.linalg.norm(pts[ground], axis=1) - 1.2 / -dirs[kept][ground, 2]
    assert 0.8 * sigma < np.std(range_err) < 1.0 * sigma and abs(range_err.mean()) < 0.1 * sigma


def test_cylinder_cap_capsule_end_and_ellipsoid_axis_closed_forms():
    down = np.array([[0.0, 0.0, -2.0]])
    cyl = np.array([[1.0, 2.0, 0.5, 0.4, 1.0, 0.0]])  # top cap at z = 1.0
    assert P.hit_cylinder(np.array([1.1, 2.0, 3.0]), down, cyl)[0] == pytest.approx((3.0 - 1.0) / 2)
    side = np.array([[1.0, 0.0, 0.0]])
    assert P.hit_cylinder(np.array([-2.0, 2.0, 0.5]), side, cyl)[0] == pytest.approx(3.0 - 0.4)
    cap = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.3]])  # vertical capsule, top end sphere at z = 2
    assert P.hit_capsule(np.array([0.0, 0.0, 5.0]), down, cap)[0] == pytest.approx((5.0 - 2.3) / 2)
    assert P.hit_capsule(np.array([-4.0, 0.0, 1.0]), side, cap)[0] == pytest.approx(4.0 - 0.3)
    ell = np.array([[0.0, 0.0, 0.0, 2.0, 1.0, 0.5, np.pi / 2]])  # yawed 90 deg: the 2 m axis along y
    assert P.hit_ellipsoid(np.array([0.0, -5.0, 0.0]), np.array([[0.0, 1.0, 0.0]]), ell)[0] == pytest.approx(3.0)
    assert P.hit_ellipsoid(np.array([-5.0, 0.0, 0.0]), side, ell)[0] == pytest.approx(4.0)
    inside = P.hit_sphere(np.zeros(3), side, np.array([[0.0, 0.0, 0.0, 1.0]]))
    assert np.isinf(inside[0])  # rays starting inside a solid ignore it
