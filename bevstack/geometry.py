"""The one module that owns coordinate frames and transforms (see docs/architecture.md).

Frames (nuScenes): *global* (map), *ego* (x forward, y left, z up; origin on the ground under
the rear axle, at the key frame's LIDAR_TOP timestamp), *sensor* (lidar / camera: x right,
y down, z forward for cameras).  bevstack keeps boxes, map rasters and trajectories in the
ego frame.  Units: metres, radians, m/s.  Quaternions are (w, x, y, z) as in nuScenes.

Box layout, everywhere: ``(x, y, z, w, l, h, yaw, vx, vy)`` -- geometric centre, nuScenes
``wlh`` sizes (w along the box's y axis, l along its x axis), yaw about +z from +x.
"""
from __future__ import annotations

import numpy as np

BOX_DIM = 9
X, Y, Z, W, L, H, YAW, VX, VY = range(BOX_DIM)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], axis=-1).reshape(q.shape[:-1] + (3, 3))


def yaw_to_quat(yaw: np.ndarray) -> np.ndarray:
    """(...,) yaw about +z -> (..., 4) quaternions (w, x, y, z)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    zeros = np.zeros_like(yaw)
    return np.stack([np.cos(yaw / 2), zeros, zeros, np.sin(yaw / 2)], axis=-1)


def quat_to_yaw(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions -> (...,) yaw of the rotated x axis in the x-y plane.

    Same as pyquaternion's ``yaw_pitch_roll[0]`` used by the devkit for boxes.
    """
    rot = quat_to_matrix(q)
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def make_transform(translation, rotation) -> np.ndarray:
    """4x4 homogeneous transform from a translation (3,) and a quaternion (4,) or matrix (3, 3)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    mat = np.eye(4)
    mat[:3, :3] = quat_to_matrix(rotation) if rotation.shape == (4,) else rotation
    mat[:3, 3] = np.asarray(translation, dtype=np.float64)
    return mat


def invert_transform(mat: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) rigid transforms."""
    mat = np.asarray(mat, dtype=np.float64)
    rot_t = np.swapaxes(mat[..., :3, :3], -1, -2)
    out = np.zeros_like(mat)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ mat[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def transform_points(mat: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points."""
    points = np.asarray(points, dtype=np.float64)
    return points @ mat[:3, :3].T + mat[:3, 3]


def project_points(ego2img: np.ndarray, points: np.ndarray, eps: float = 1e-5):
    """Project (N, 3) ego points with a 4x4 ``ego2img`` -> (N, 2) pixels and (N,) depth (m)."""
    hom = transform_points(ego2img, points)
    depth = hom[:, 2]
    uv = hom[:, :2] / np.maximum(depth, eps)[:, None]
    return uv, depth


def camera_ego2img(intrinsic: np.ndarray, cam2ego: np.ndarray) -> np.ndarray:
    """4x4 matrix mapping homogeneous ego points to (u*d, v*d, d, 1) for a pinhole camera."""
    viewpad = np.eye(4)
    viewpad[:3, :3] = np.asarray(intrinsic, dtype=np.float64)
    return viewpad @ invert_transform(cam2ego)


def boxes_transform(boxes: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """Move (N, 9) boxes by a rigid 4x4 transform whose rotation is about z only (ego<->global
    up to roll/pitch, which nuScenes boxes ignore): centres, yaws and velocities change."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM).copy()
    rot = mat[:3, :3]
    yaw_delta = np.arctan2(rot[1, 0], rot[0, 0])
    boxes[:, :3] = transform_points(mat, boxes[:, :3])
    boxes[:, YAW] = wrap_angle(boxes[:, YAW] + yaw_delta)
    vel = boxes[:, VX:VY + 1]
    boxes[:, VX:VY + 1] = vel @ rot[:2, :2].T
    return boxes


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def points_in_boxes(xyz: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N, 3) points, (G, >=7) boxes -> (N, G) bool: point n lies inside box g (edges included)."""
    rel = xyz[:, None, :] - boxes[None, :, :3]
    c, s = np.cos(boxes[:, YAW]), np.sin(boxes[:, YAW])
    lx, ly = c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]
    return (np.abs(lx) <= boxes[:, L] / 2) & (np.abs(ly) <= boxes[:, W] / 2) & (np.abs(rel[..., 2]) <= boxes[:, H] / 2)


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, >=7) boxes -> (N, 8, 3) corners; order: 4 bottom (front-left, front-right, rear-right,
    rear-left), then the 4 top in the same order."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, boxes.shape[-1])
    half_l, half_w, half_h = boxes[:, L] / 2, boxes[:, W] / 2, boxes[:, H] / 2
    sx = np.array([1, 1, -1, -1, 1, 1, -1, -1])
    sy = np.array([1, -1, -1, 1, 1, -1, -1, 1])
    sz = np.array([-1, -1, -1, -1, 1, 1, 1, 1])
    local = np.stack([sx * half_l[:, None], sy * half_w[:, None], sz * half_h[:, None]], axis=-1)
    cos, sin = np.cos(boxes[:, YAW])[:, None], np.sin(boxes[:, YAW])[:, None]
    x = local[..., 0] * cos - local[..., 1] * sin
    y = local[..., 0] * sin + local[..., 1] * cos
    return np.stack([x, y, local[..., 2]], axis=-1) + boxes[:, None, :3]


def bev_grid_to_ego(bev_range, shape) -> np.ndarray:
    """Ego (x, y) of the centre of each cell of a BEV raster -> (H, W, 2).

    BEV rasters are indexed ``[row, col]`` with row along +x (forward) from ``x_min`` and col
    along +y (left) from ``y_min``: ``bev_range = (x_min, y_min, x_max, y_max)``.
    """
    x_min, y_min, x_max, y_max = bev_range
    rows, cols = shape
    xs = x_min + (np.arange(rows) + 0.5) * (x_max - x_min) / rows
    ys = y_min + (np.arange(cols) + 0.5) * (y_max - y_min) / cols
    return np.stack(np.meshgrid(xs, ys, indexing='ij'), axis=-1)


# ----------------------------------------------------------------------------- augmentation
# (added by the dataset area: BEV and image augmentations are transforms of these frames)

def bev_aug_matrix(rotation: float = 0.0, scale: float = 1.0, flip_x: bool = False,
                   flip_y: bool = False) -> np.ndarray:
    """4x4 BEV augmentation about the ego origin: reflect (x -> -x / y -> -y), rotate about
    +z by ``rotation``, then scale uniformly; maps an ego point to the augmented ego frame."""
    reflect = np.diag([-1.0 if flip_x else 1.0, -1.0 if flip_y else 1.0, 1.0, 1.0])
    cos, sin = np.cos(rotation), np.sin(rotation)
    rot = np.eye(4)
    rot[:2, :2] = [[cos, -sin], [sin, cos]]
    return np.diag([scale, scale, scale, 1.0]) @ rot @ reflect


def boxes_bev_affine(boxes: np.ndarray, mat: np.ndarray) -> np.ndarray:
    """Move (N, 9) boxes by a 4x4 BEV similarity (rotation about z, uniform scale, reflections):
    centres move, sizes scale, yaw follows the box's heading vector, velocities transform."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_DIM).copy()
    lin = mat[:2, :2]
    scale = np.sqrt(abs(np.linalg.det(lin)))
    heading = np.stack([np.cos(boxes[:, YAW]), np.sin(boxes[:, YAW])], axis=-1) @ lin.T
    boxes[:, :3] = transform_points(mat, boxes[:, :3])
    boxes[:, W:H + 1] *= scale
    boxes[:, YAW] = wrap_angle(np.arctan2(heading[:, 1], heading[:, 0]))
    boxes[:, VX:VY + 1] = boxes[:, VX:VY + 1] @ lin.T
    return boxes


def image_affine_ego2img(ego2img: np.ndarray, pixel_affine: np.ndarray) -> np.ndarray:
    """Compose (..., 4, 4) ``ego2img`` with (..., 3, 3) pixel affines (u', v', 1) = A (u, v, 1) of an
    image resize/crop/flip, so the result projects ego points onto the augmented image."""
    pixel_affine = np.asarray(pixel_affine, dtype=np.float64)
    lift = np.broadcast_to(np.eye(4), pixel_affine.shape[:-2] + (4, 4)).copy()
    lift[..., :3, :3] = pixel_affine
    return lift @ np.asarray(ego2img, dtype=np.float64)


def ego_to_bev_pixels(points_xy: np.ndarray, bev_range, resolution: float) -> np.ndarray:
    """(N, 2) ego (x, y) -> (N, 2) continuous raster coordinates (row, col) whose integers are
    cell centres, in the ``[row, col]`` BEV convention of :func:`bev_grid_to_ego`."""
    x_min, y_min = bev_range[0], bev_range[1]
    points_xy = np.asarray(points_xy, dtype=np.float64)
    return np.stack([(points_xy[:, 0] - x_min) / resolution - 0.5,
                     (points_xy[:, 1] - y_min) / resolution - 0.5], axis=-1)


# KITTI's rectified camera frame (x right, y down, z forward) -> a LiDAR frame (x forward, y left, z up) with the
# two at one origin: the default when a KITTI-format folder has no calib/ (KITTI devkit readme, object labels).
KITTI_CAM_TO_LIDAR = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def kitti_boxes_to_lidar(location: np.ndarray, hwl: np.ndarray, rotation_y: np.ndarray,
                         cam2lidar: np.ndarray = KITTI_CAM_TO_LIDAR) -> np.ndarray:
    """KITTI ``label_2`` boxes -> (G, 9) boxes ``(x, y, z, w, l, h, yaw, 0, 0)`` in the LiDAR frame.

    KITTI (devkit readme): ``location`` is the bottom-face centre in the rectified camera frame, ``hwl`` the
    height, width, length, ``rotation_y`` the turn about the camera's y (down) axis, 0 when the object's length
    points along the camera's +x. ``cam2lidar`` (4x4) maps rectified-camera points to the LiDAR frame
    (inv(Tr_velo_to_cam) @ inv(R0_rect) with a calib file). The centre moves up by h / 2 (-y in the camera);
    the yaw is the heading vector (cos ry, 0, -sin ry) turned into the LiDAR frame (equal to -ry - pi / 2 for the
    default axes, mmdet3d's rule)."""
    loc = np.asarray(location, np.float64).reshape(-1, 3)
    hwl = np.asarray(hwl, np.float64).reshape(-1, 3)
    ry = np.asarray(rotation_y, np.float64).reshape(-1)
    centre = loc - np.c_[np.zeros(len(loc)), hwl[:, 0] / 2, np.zeros(len(loc))]
    heading = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry)], 1) @ np.asarray(cam2lidar)[:3, :3].T
    boxes = np.zeros((len(loc), BOX_DIM))
    boxes[:, :3] = transform_points(cam2lidar, centre)
    boxes[:, W], boxes[:, L], boxes[:, H] = hwl[:, 1], hwl[:, 2], hwl[:, 0]
    boxes[:, YAW] = wrap_angle(np.arctan2(heading[:, 1], heading[:, 0]))
    return boxes
