"""The nuScenes-like sensor rig: six cameras and LIDAR_TOP with realistic calibrations."""
from __future__ import annotations

import numpy as np

from bevstack.geometry import make_transform

# channel: (translation (m, ego frame), yaw (deg), focal at 1600 px width).  Values are close to
# the nuScenes calibrations (camera heights ~1.5 m, FRONT/side focal ~1260 px, BACK ~800 px).
CAMERA_RIG = {
    'CAM_FRONT': ((1.70, 0.02, 1.51), 0.0, 1266.0),
    'CAM_FRONT_RIGHT': ((1.55, -0.49, 1.49), -55.0, 1260.0),
    'CAM_FRONT_LEFT': ((1.52, 0.49, 1.51), 55.0, 1257.0),
    'CAM_BACK': ((0.03, 0.01, 1.58), 180.0, 809.0),
    'CAM_BACK_LEFT': ((1.04, 0.81, 1.56), 110.0, 1256.0),
    'CAM_BACK_RIGHT': ((1.03, -0.81, 1.56), -110.0, 1259.0),
}
LIDAR_TRANSLATION = (0.94, 0.0, 1.84)
LIDAR_YAW_DEG = -90.0  # nuScenes' LIDAR_TOP x axis points to the ego's right
# Time offset of each camera's exposure from the LiDAR key frame (s): cameras fire as the
# LiDAR sweeps past them.
CAMERA_TIME_OFFSET = {'CAM_FRONT': 0.012, 'CAM_FRONT_RIGHT': 0.020, 'CAM_FRONT_LEFT': 0.004,
                      'CAM_BACK': -0.038, 'CAM_BACK_LEFT': -0.013, 'CAM_BACK_RIGHT': 0.037}
NATIVE_WIDTH, NATIVE_HEIGHT = 1600, 900

# Camera axes (x right, y down, z forward) expressed in the ego frame (x fwd, y left, z up).
_CAM_BASE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _rot_x(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """3x3 rotation -> unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(rot, dtype=np.float64)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2
    y = np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2
    z = np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def camera_calibration(channel: str, image_size: tuple, rng=None) -> dict:
    """Calibration of one camera: translation, rotation quaternion, 3x3 intrinsic, cam2ego 4x4.

    `rng` adds a small per-log mounting jitter (< 0.5 deg, < 1 cm) as real rigs have."""
    (tx, ty, tz), yaw, focal = CAMERA_RIG[channel]
    width, height = image_size
    pitch, d_yaw, d_t = 0.0, 0.0, np.zeros(3)
    if rng is not None:
        pitch, d_yaw = rng.normal(0, 0.3), rng.normal(0, 0.3)
        d_t = rng.normal(0, 0.005, 3)
    rot = _rot_z(yaw + d_yaw) @ _CAM_BASE @ _rot_x(-pitch)
    scale = width / NATIVE_WIDTH
    intrinsic = np.array([[focal * scale, 0, width / 2], [0, focal * scale, height / 2], [0, 0, 1]])
    quat = matrix_to_quat(rot)
    trans = np.array([tx, ty, tz]) + d_t
    return {'translation': trans, 'rotation': quat, 'intrinsic': intrinsic,
            'cam2ego': make_transform(trans, quat)}


def lidar_calibration() -> dict:
    quat = matrix_to_quat(_rot_z(LIDAR_YAW_DEG))
    trans = np.array(LIDAR_TRANSLATION)
    return {'translation': trans, 'rotation': quat, 'lidar2ego': make_transform(trans, quat)}
