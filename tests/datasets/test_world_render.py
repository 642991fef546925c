"""Rendered sensors agree with the tables: projected GT boxes land on their objects' pixels,
LiDAR points fall in annotated boxes, the tiled ray caster equals the brute-force one."""
from pathlib import Path

import cv2
import numpy as np
import pytest
from nuscenes import NuScenes
from nuscenes.eval.detection.utils import category_to_detection_name
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import BoxVisibility, points_in_box, view_points

from bevstack.constants import CAMERAS, DETECTION_CLASSES
from bevstack.datasets.synthetic.core import raycast
from bevstack.datasets.synthetic.driving.classes import CLASS_COLOR
from bevstack.datasets.synthetic.core.camera import pixel_bounds, pixel_rays
from bevstack.datasets.synthetic.core.rig import camera_calibration


@pytest.fixture(scope='module')
def nusc(synthetic_root, synthetic_version):
    return NuScenes(synthetic_version, str(synthetic_root), verbose=False)


def _semantic_path(root: Path, filename: str) -> Path:
    parts = Path(filename).parts
    return root / 'semantic' / Path(*parts[1:-1]) / (Path(parts[-1]).stem + '.png')


def test_projected_box_centre_lands_on_its_object(nusc, synthetic_root):
    n_checked, n_sem, n_color = 0, 0, 0
    for sample in nusc.sample:
        for cam in CAMERAS:
            path, boxes, intrinsic = nusc.get_sample_data(sample['data'][cam], box_vis_level=BoxVisibility.ALL)
            img = cv2.imread(path)[:, :, ::-1].astype(np.float64)
            fname = nusc.get('sample_data', sample['data'][cam])['filename']
            sem = cv2.imread(str(_semantic_path(Path(synthetic_root), fname)), cv2.IMREAD_UNCHANGED)
            depth = cv2.imread(str(_semantic_path(Path(synthetic_root), fname)).replace('/semantic/', '/depth/'),
                               cv2.IMREAD_UNCHANGED)
            assert depth.dtype == np.uint16 and depth.shape == sem.shape == img.shape[:2]
            for box in boxes:
                ann = nusc.get('sample_annotation', box.token)
                if ann['visibility_token'] != '4' or box.center[2] > 40:
                    continue
                u, v = view_points(box.center[:, None], np.asarray(intrinsic), normalize=True)[:2, 0].astype(int)
                cls = DETECTION_CLASSES.index(category_to_detection_name(ann['category_name']))
                n_checked += 1
                n_sem += sem[v, u] == 10 + cls
                if sem[v, u] == 10 + cls:  # depth (mm) of the visible surface: in front of the centre
                    surface = depth[v, u] / 1000.0
                    assert box.center[2] - 0.5 * np.hypot(*box.wlh[:2]) - 0.1 <= surface <= box.center[2] + 0.05
                rgb = img[v, u] / np.linalg.norm(img[v, u])
                palette = CLASS_COLOR / np.linalg.norm(CLASS_COLOR, axis=1, keepdims=True)
                n_color += int(np.argmax(palette @ rgb) == cls)
    assert n_checked >= 10
    assert n_sem / n_checked > 0.9, (n_sem, n_checked)
    assert n_color / n_checked > 0.6, (n_color, n_checked)


def test_lidar_points_fall_in_annotated_boxes(nusc):
    sample = nusc.sample[1]
    sd = nusc.get('sample_data', sample['data']['LIDAR_TOP'])
    pc = LidarPointCloud.from_file(str(Path(nusc.dataroot) / sd['filename']))
    assert pc.points.shape[0] == 4 and pc.points.shape[1] > 10000
    _, boxes, _ = nusc.get_sample_data(sd['token'])  # boxes in the LiDAR frame
    for box in boxes:
        ann = nusc.get('sample_annotation', box.token)
        inside = int(points_in_box(box, pc.points[:3]).sum())
        assert abs(inside - ann['num_lidar_pts']) <= max(2, 0.05 * ann['num_lidar_pts']), (inside, ann)
    assert max(nusc.get('sample_annotation', b.token)['num_lidar_pts'] for b in boxes) > 50


def test_tiled_caster_matches_brute_force():
    rng = np.random.default_rng(0)
    boxes = np.c_[rng.uniform(-30, 30, (40, 2)), np.zeros(40), rng.uniform(0.4, 3, (40, 2)),
                  rng.uniform(0.5, 4, 40), rng.uniform(-3, 3, 40)]
    boxes[:, 2] = boxes[:, 5] / 2
    origin = np.array([0.3, 0.2, 1.6])
    cal = camera_calibration('CAM_FRONT_LEFT', (160, 96))
    rot = cal['cam2ego'][:3, :3]
    dirs = pixel_rays(cal['intrinsic'], 160, 96) @ rot.T
    brute = raycast.cast_boxes(origin, dirs, boxes)
    tiled = raycast.cast_boxes_grid(origin, dirs, (96, 160), boxes,
                                    pixel_bounds(boxes, origin, rot, cal['intrinsic'], (160, 96)))
    assert (brute[1] >= 0).mean() > 0.02
    assert np.array_equal(brute[1], tiled[1]) and np.allclose(brute[0], tiled[0])
    assert np.array_equal(brute[3], tiled[3])
    # z-culling the last 20 boxes (as buildings are) changes no winner, only their crossing counts
    culled = raycast.cast_boxes_grid(origin, dirs, (96, 160), boxes,
                                     pixel_bounds(boxes, origin, rot, cal['intrinsic'], (160, 96)), n_exact=20)
    assert np.array_equal(brute[1], culled[1]) and np.array_equal(brute[3][:20], culled[3][:20])
    assert (culled[3][20:] <= brute[3][20:]).all()


def test_preview_contact_sheet(synthetic_root, synthetic_version, tmp_path):
    from bevstack.datasets.synthetic.driving.preview import save_preview
    out = save_preview(synthetic_root, synthetic_version, tmp_path / 'preview.png')
    img = cv2.imread(str(out))
    assert img.shape == (2 * 112, 3 * 200 + 2 * 112, 3)
    assert img[:, 3 * 200:].std() > 10  # the BEV panel shows the map
