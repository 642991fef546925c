"""A contact sheet of one key frame, read back through nuscenes-devkit: the six cameras with the
GT boxes projected, and a BEV panel (map mask from NuScenesMap, GT boxes, LiDAR points)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from bevstack.constants import CAMERAS, DETECTION_CLASSES

from .classes import CLASS_COLOR

_GRID = ('CAM_FRONT_LEFT', 'CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_BACK_LEFT', 'CAM_BACK', 'CAM_BACK_RIGHT')
_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def _class_color(category: str):
    from nuscenes.eval.detection.utils import category_to_detection_name
    name = category_to_detection_name(category)
    rgb = CLASS_COLOR[DETECTION_CLASSES.index(name)] if name else np.array([128, 128, 128])
    return tuple(int(v) for v in rgb[::-1])  # BGR


def _camera_panel(nusc, sample, cam):
    from nuscenes.utils.geometry_utils import BoxVisibility, view_points
    path, boxes, intrinsic = nusc.get_sample_data(sample['data'][cam], box_vis_level=BoxVisibility.ANY)
    img = cv2.imread(path)
    for box in boxes:
        corners = view_points(box.corners(), np.asarray(intrinsic), normalize=True)[:2].T.astype(int)
        color = _class_color(nusc.get('sample_annotation', box.token)['category_name'])
        for a, b in _EDGES:
            cv2.line(img, tuple(corners[a]), tuple(corners[b]), color, 1, cv2.LINE_AA)
    cv2.putText(img, cam, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _bev_panel(nusc, sample, size: int, extent: float = 60.0):
    """Ego-centred BEV, x forward = up: drivable area, dividers, crossings, LiDAR points, boxes."""
    from nuscenes.map_expansion.map_api import NuScenesMap
    from nuscenes.utils.data_classes import LidarPointCloud
    sd = nusc.get('sample_data', sample['data']['LIDAR_TOP'])
    pose = nusc.get('ego_pose', sd['ego_pose_token'])
    location = nusc.get('log', nusc.get('scene', sample['scene_token'])['log_token'])['location']
    nmap = NuScenesMap(nusc.dataroot, location)
    yaw = np.arctan2(*_yaw_vector(pose['rotation'])[::-1])
    layers = ['drivable_area', 'ped_crossing', 'lane_divider', 'road_divider']
    masks = nmap.get_map_mask((pose['translation'][0], pose['translation'][1], 2 * extent, 2 * extent),
                              np.rad2deg(yaw), layers, (size, size))  # rows along +y of the patch
    img = np.full((size, size, 3), 40, np.uint8)
    for mask, color in zip(masks, [(90, 90, 90), (200, 200, 200), (255, 255, 255), (0, 200, 255)]):
        img[mask > 0] = color
    img = np.ascontiguousarray(np.rot90(img[::-1], 1))  # patch x (ego forward) up, y (left) left
    scale = size / (2 * extent)

    def to_px(xy_ego):
        return np.stack([size / 2 - xy_ego[:, 1] * scale, size / 2 - xy_ego[:, 0] * scale], -1).astype(int)

    pc = LidarPointCloud.from_file(str(Path(nusc.dataroot) / sd['filename']))
    cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
    from pyquaternion import Quaternion
    pts = Quaternion(cs['rotation']).rotation_matrix @ pc.points[:3] + np.asarray(cs['translation'])[:, None]
    px = to_px(pts[:2].T)
    ok = (px >= 0).all(1) & (px < size).all(1) & (pts[2] > 0.2)
    img[px[ok, 1], px[ok, 0]] = (255, 120, 0)
    _, boxes, _ = nusc.get_sample_data(sd['token'], use_flat_vehicle_coordinates=True)
    for box in boxes:
        corners = to_px(box.bottom_corners()[:2].T)
        color = _class_color(nusc.get('sample_annotation', box.token)['category_name'])
        cv2.polylines(img, [corners.reshape(-1, 1, 2)], True, color, 1, cv2.LINE_AA)
    cv2.drawMarker(img, (size // 2, size // 2), (0, 0, 255), cv2.MARKER_TRIANGLE_UP, 8)
    return img


def _yaw_vector(quat):
    w, x, y, z = quat
    return np.array([1 - 2 * (y * y + z * z), 2 * (x * y + z * w)])


def save_preview(dataroot, version: str, out_path, sample_index: int = 0) -> Path:
    """Write the contact sheet of `nusc.sample[sample_index]` to `out_path` (PNG); returns it."""
    from nuscenes import NuScenes
    nusc = NuScenes(version, str(dataroot), verbose=False)
    sample = nusc.sample[sample_index]
    cams = [_camera_panel(nusc, sample, cam) for cam in _GRID if cam in CAMERAS]
    grid = np.concatenate([np.concatenate(cams[:3], 1), np.concatenate(cams[3:], 1)], 0)
    bev = _bev_panel(nusc, sample, grid.shape[0])
    out = Path(out_path)
    cv2.imwrite(str(out), np.concatenate([grid, bev], 1))
    return out
