"""Small builders of synthetic arrays for the dataset-area tests (no data on disk)."""
import numpy as np
import shapely

from bevstack.geometry import make_transform, yaw_to_quat
from bevstack.datasets.transforms import LocationGeometry

# Ego pose used by the map tests: at global (100, 200), facing global +y (yaw 90 deg), so
# ego +x = global +y and ego +y = global -x.
EGO2GLOBAL = make_transform([100.0, 200.0, 0.0], yaw_to_quat(np.pi / 2))


def tiny_map() -> LocationGeometry:
    """A road along global y (ego x) with a divider at ego y = -3.04, a ped crossing at ego
    x in [10, 14], y in [-2, 2], and road edges at ego y = +-5."""
    divider = shapely.LineString([(103.04, 150.0), (103.04, 250.0)])  # off the half-cell
    crossing = shapely.box(98.0, 210.0, 102.0, 214.0)
    road = shapely.box(95.0, 0.0, 105.0, 400.0)
    return LocationGeometry({'lane_divider': [divider], 'road_divider': [],
                             'ped_crossing': [crossing], 'road_segment': [road], 'lane': []})


def camera_ego2img(width=320, height=180, yaw=0.0):
    """(4, 4) ego2img of a forward-looking pinhole camera 1.5 m above the ego origin."""
    from bevstack.geometry import camera_ego2img as c2i
    intrinsic = np.array([[200.0, 0, width / 2], [0, 200.0, height / 2], [0, 0, 1]])
    # camera axes in ego: x_cam = -y_ego, y_cam = -z_ego, z_cam = +x_ego, then yaw about z
    base = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
    rot_z = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    cam2ego = make_transform([1.0, 0.0, 1.5], rot_z @ base)
    return c2i(intrinsic, cam2ego)


def results_with_objects(num=5, seed=0, fut=12, past=4):
    """A results dict with ``num`` random GT objects and their trajectories."""
    rng = np.random.default_rng(seed)
    boxes = np.zeros((num, 9))
    boxes[:, :2] = rng.uniform(-40, 40, (num, 2))
    boxes[:, 3:6] = rng.uniform(0.5, 4.0, (num, 3))
    boxes[:, 6] = rng.uniform(-np.pi, np.pi, num)
    boxes[:, 7:9] = rng.normal(0, 3, (num, 2))
    steps = np.arange(1, fut + 1)[None, :, None] * 0.5
    traj = boxes[:, None, 7:9] * steps
    return dict(token='tok0', scene_token='scene0', timestamp=123, location='boston-seaport',
                ego2global=EGO2GLOBAL, cam_names=['CAM_FRONT'], sample_idx=0,
                ego2img=camera_ego2img()[None], bev_aug=np.eye(4),
                gt_boxes=boxes, gt_labels=rng.integers(0, 10, num),
                gt_attrs=rng.integers(-1, 8, num),
                gt_names=np.array([f'n{i}' for i in range(num)]),
                instance_tokens=np.array([f'inst{i}' for i in range(num)]),
                num_lidar_pts=rng.integers(0, 3, num), num_radar_pts=np.zeros(num, int),
                gt_traj=traj, gt_traj_mask=np.ones((num, fut), bool),
                gt_past=-traj[:, :past][:, ::-1], gt_past_mask=np.ones((num, past), bool))
