"""BEV augmentation keeps boxes, velocities, map, trajectories and ego2img consistent."""
import random

import numpy as np
import pytest

from bevstack.geometry import bev_aug_matrix, boxes_bev_affine, ego_to_bev_pixels, project_points
from bevstack.datasets.transforms import GlobalRotScaleFlipBEV, MapRasterizer
from bevstack.datasets.transforms.bev_aug import apply_bev_aug
from data_test_utils import EGO2GLOBAL, results_with_objects, tiny_map

AUGS = [bev_aug_matrix(0.3, 1.05, False, True), bev_aug_matrix(-1.2, 0.95, True, False),
        bev_aug_matrix(2.5, 1.0, True, True), bev_aug_matrix(0.0, 1.0, False, False)]


def _cell(xy, rast):
    row, col = np.round(ego_to_bev_pixels(np.atleast_2d(xy), rast.bev_range,
                                          rast.resolution)).astype(int).T
    return row, col


@pytest.mark.parametrize('aug', AUGS)
def test_boxes_on_map_and_trajectories_follow_the_lane(aug):
    """An agent on the divider (ego y = -3.04) heading +x with a 6 s future along the divider:
    after augmentation its centre and every future point still lie on the augmented divider."""
    rast = MapRasterizer(bev_range=(-30, -30, 30, 30), resolution=0.15, thickness=3)
    results = results_with_objects(num=1)
    results['gt_boxes'] = np.array([[4.0, -3.04, 0.8, 1.9, 4.5, 1.6, 0.0, 2.0, 0.0]])
    results['gt_traj'] = np.stack([np.arange(1, 13) * 1.0, np.zeros(12)], -1)[None]
    results.update(data_root='unused', location='x')
    results = apply_bev_aug(results, aug)
    gt_map = rast.rasterize(tiny_map(), EGO2GLOBAL, results['bev_aug'])
    box = results['gt_boxes'][0]
    row, col = _cell(box[:2], rast)
    assert gt_map[0, row, col].all()  # centre on the divider
    rows, cols = _cell(box[:2] + results['gt_traj'][0], rast)
    assert gt_map[0, rows, cols].all()  # future on the divider
    heading = np.array([np.cos(box[6]), np.sin(box[6])])
    steps = np.diff(np.vstack([[0, 0], results['gt_traj'][0]]), axis=0)
    np.testing.assert_allclose(steps / np.linalg.norm(steps, axis=1, keepdims=True),
                               np.repeat(heading[None], 12, 0), atol=1e-9)
    vel = box[7:9]  # the velocity turns with the heading and scales with the scene
    np.testing.assert_allclose(vel, 2.0 * abs(np.linalg.det(aug[:2, :2])) ** 0.5 * heading, atol=1e-9)


@pytest.mark.parametrize('aug', AUGS)
def test_ego2img_sees_the_same_pixel_after_aug(aug):
    results = results_with_objects(num=3)
    points = np.array([[12.0, 1.0, 0.5], [20.0, -4.0, 1.0], [8.0, 2.0, 0.0]])
    uv_before, depth_before = project_points(results['ego2img'][0], points)
    results = apply_bev_aug(results, aug)
    moved = points @ aug[:3, :3].T + aug[:3, 3]
    uv_after, depth_after = project_points(results['ego2img'][0], moved)
    np.testing.assert_allclose(uv_after, uv_before, atol=1e-6)
    np.testing.assert_allclose(depth_after, depth_before, atol=1e-6)


def test_box_corners_and_sizes_follow_similarity():
    from bevstack.geometry import box_corners
    results = results_with_objects(num=6, seed=3)
    for aug in AUGS:
        out = boxes_bev_affine(results['gt_boxes'], aug)
        want = box_corners(results['gt_boxes']) @ aug[:3, :3].T + aug[:3, 3]
        got = box_corners(out)
        # a reflection reorders corners: compare as sets per box
        for g, w in zip(got, want):
            d = np.linalg.norm(g[:, None] - w[None], axis=-1)
            assert d.min(axis=1).max() < 1e-9


def test_random_transform_records_bev_aug_and_is_seeded():
    t = GlobalRotScaleFlipBEV()
    outs = []
    for _ in range(2):
        random.seed(7)
        outs.append(t(results_with_objects(num=4)))
    np.testing.assert_array_equal(outs[0]['bev_aug'], outs[1]['bev_aug'])
    np.testing.assert_allclose(outs[0]['gt_boxes'], outs[1]['gt_boxes'])
    assert not np.allclose(outs[0]['bev_aug'], np.eye(4))
    # identity ranges and no flips leave everything unchanged
    ident = GlobalRotScaleFlipBEV(rot_range=(0, 0), scale_range=(1, 1), flip_x_prob=0,
                                  flip_y_prob=0)(results_with_objects(num=4))
    np.testing.assert_allclose(ident['gt_boxes'], results_with_objects(num=4)['gt_boxes'])
    np.testing.assert_allclose(ident['bev_aug'], np.eye(4))
