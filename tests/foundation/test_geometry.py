"""geometry.py: quaternions vs pyquaternion, rigid transforms, box moves, projection, BEV grid."""
import numpy as np
from pyquaternion import Quaternion

from bevstack import geometry as geo


def test_quaternions_match_pyquaternion():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(20, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    mats = geo.quat_to_matrix(quats)
    for q, m in zip(quats, mats):
        assert np.allclose(m, Quaternion(q).rotation_matrix, atol=1e-12)
    yaws = rng.uniform(-np.pi, np.pi, 20)
    assert np.allclose(geo.quat_to_yaw(geo.yaw_to_quat(yaws)), yaws, atol=1e-12)
    for y in yaws[:5]:
        assert np.isclose(geo.quat_to_yaw(geo.yaw_to_quat(y)), Quaternion(axis=[0, 0, 1], angle=y).yaw_pitch_roll[0])


def test_invert_and_transform_points():
    mat = geo.make_transform([1.0, -2.0, 0.5], geo.yaw_to_quat(0.7))
    pts = np.random.default_rng(1).normal(size=(10, 3))
    back = geo.transform_points(geo.invert_transform(mat), geo.transform_points(mat, pts))
    assert np.allclose(back, pts)
    assert np.allclose(geo.invert_transform(mat) @ mat, np.eye(4))


def test_boxes_transform_moves_centre_yaw_and_velocity():
    boxes = np.array([[10.0, 0.0, 1.0, 2.0, 4.0, 1.5, 0.0, 5.0, 0.0]])
    ego2global = geo.make_transform([100.0, 50.0, 0.0], geo.yaw_to_quat(np.pi / 2))
    out = geo.boxes_transform(boxes, ego2global)
    assert np.allclose(out[0, :3], [100.0, 60.0, 1.0])
    assert np.isclose(out[0, geo.YAW], np.pi / 2)
    assert np.allclose(out[0, 7:9], [0.0, 5.0], atol=1e-12)
    assert np.allclose(out[0, 3:6], boxes[0, 3:6])
    back = geo.boxes_transform(out, geo.invert_transform(ego2global))
    assert np.allclose(back, boxes)


def test_box_corners_extent():
    corners = geo.box_corners(np.array([[0, 0, 1, 2.0, 4.0, 2.0, np.pi / 2, 0, 0]]))[0]
    assert np.allclose(corners[:, 0].max(), 1.0) and np.allclose(corners[:, 1].max(), 2.0)
    assert np.allclose(corners[:4, 2], 0.0) and np.allclose(corners[4:, 2], 2.0)


def test_camera_projection_of_a_point_ahead():
    intrinsic = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    # camera looking forward along ego +x: camera z = ego x, camera x = -ego y, camera y = -ego z
    cam_rot = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    cam2ego = geo.make_transform([1.5, 0.0, 1.5], cam_rot)
    ego2img = geo.camera_ego2img(intrinsic, cam2ego)
    uv, depth = geo.project_points(ego2img, np.array([[11.5, 1.0, 1.5]]))
    assert np.isclose(depth[0], 10.0)
    assert np.allclose(uv[0], [320 - 50.0, 240.0])


def test_bev_grid_convention_rows_x_cols_y():
    grid = geo.bev_grid_to_ego((-30, -15, 30, 15), (400, 200))
    assert grid.shape == (400, 200, 2)
    assert np.allclose(grid[0, 0], [-29.925, -14.925]) and np.allclose(grid[-1, 0, 0], 29.925)
    assert np.allclose(grid[0, -1, 1], 14.925)
