"""Sensor rigs: the nuScenes-like six cameras and LIDAR_TOP, the 4-camera robot rig and a rectified
stereo pair; every camera is a level pinhole in the ego frame (x forward, y left, z up)."""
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
ROBOT_CAMERAS = ('CAM_FRONT', 'CAM_LEFT', 'CAM_BACK', 'CAM_RIGHT')
ROBOT_CAMERA_HEIGHT = 0.6
STEREO_CAMERAS = ('CAM_STEREO_LEFT', 'CAM_STEREO_RIGHT')
STEREO_BASELINE = 0.12  # m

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


def pinhole_calibration(translation, yaw_deg: float, focal: float, image_size: tuple, pitch_deg: float = 0.0) -> dict:
    """Calibration of a level pinhole camera looking along ego yaw `yaw_deg` (pitch down > 0)."""
    width, height = image_size
    rot = _rot_z(yaw_deg) @ _CAM_BASE @ _rot_x(-pitch_deg)
    intrinsic = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
    quat = matrix_to_quat(rot)
    trans = np.asarray(translation, dtype=np.float64)
    return {'translation': trans, 'rotation': quat, 'intrinsic': intrinsic,
            'cam2ego': make_transform(trans, quat)}


def camera_calibration(channel: str, image_size: tuple, rng=None) -> dict:
    """Calibration of one camera of the nuScenes rig: translation, rotation quaternion, 3x3
    intrinsic, cam2ego 4x4.  `rng` adds a small per-log mounting jitter (< 0.5 deg, < 1 cm)."""
    (tx, ty, tz), yaw, focal = CAMERA_RIG[channel]
    pitch, d_yaw, d_t = 0.0, 0.0, np.zeros(3)
    if rng is not None:
        pitch, d_yaw = rng.normal(0, 0.3), rng.normal(0, 0.3)
        d_t = rng.normal(0, 0.005, 3)
    scale = image_size[0] / NATIVE_WIDTH
    return pinhole_calibration(np.array([tx, ty, tz]) + d_t, yaw + d_yaw, focal * scale, image_size, pitch)


def focal_from_fov(width: int, fov_deg: float) -> float:
    """Focal length (px) of a horizontal field of view."""
    return width / 2 / np.tan(np.deg2rad(fov_deg) / 2)


def robot_rig(image_size: tuple, height: float = ROBOT_CAMERA_HEIGHT, fov_deg: float = 90.0,
              lever: float = 0.1) -> dict:
    """The seed-000 robot rig: 4 pinhole cameras, yaw 0 / 90 / 180 / 270 deg, `height` m above the
    base, `lever` m out from its centre; channel -> calibration."""
    focal = focal_from_fov(image_size[0], fov_deg)
    out = {}
    for ch, yaw in zip(ROBOT_CAMERAS, (0.0, 90.0, 180.0, 270.0)):
        a = np.deg2rad(yaw)
        out[ch] = pinhole_calibration([lever * np.cos(a), lever * np.sin(a), height], yaw, focal, image_size)
    return out


def stereo_rig(image_size: tuple, baseline: float = STEREO_BASELINE, height: float = 0.8, forward: float = 0.3,
               fov_deg: float = 70.0, pitch_deg: float = 8.0) -> dict:
    """A rectified forward stereo pair: equal intrinsics and rotation, the right camera `baseline` m
    along the left camera's x axis; channel -> calibration (each with 'baseline')."""
    if baseline <= 0:
        raise ValueError(f'stereo baseline={baseline}: must be > 0 m')
    focal = focal_from_fov(image_size[0], fov_deg)
    left = pinhole_calibration([forward, baseline / 2, height], 0.0, focal, image_size, pitch_deg)
    x_axis = left['cam2ego'][:3, 0]
    right = pinhole_calibration(left['translation'] + baseline * x_axis, 0.0, focal, image_size, pitch_deg)
    return {ch: dict(cal, baseline=float(baseline)) for ch, cal in zip(STEREO_CAMERAS, (left, right))}


def lidar_calibration() -> dict:
    quat = matrix_to_quat(_rot_z(LIDAR_YAW_DEG))
    trans = np.array(LIDAR_TRANSLATION)
    return {'translation': trans, 'rotation': quat, 'lidar2ego': make_transform(trans, quat)}
