"""`generate_indoor_world`: rooms with a corridor in the nuScenes layout, one MID-360-like LIDAR_TOP scan
per sample (x, y, z, intensity, line), the 9 indoor classes in `sample_annotation` and per instance a
true footprint polygon in samples/BEV_FOOTPRINT/<instance token>.json (issue 26, section 1)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np

from bevstack.constants import DETECTION_CLASSES, LIDAR
from bevstack.geometry import make_transform, yaw_to_quat

from ..core.images import write_png
from ..core.lidar_patterns import MID360_POINTS, cast_points, mid360_pattern
from ..core.rig import matrix_to_quat
from ..core.splits import split_scene_names
from ..core.tables import SceneData, TokenFactory, build_tables, file_name, write_tables
from .layout import CORRIDOR_WIDTH, build_layout, footprint_rings, sensor_poses
from .objects import INDOOR_CLASSES

FOOTPRINT_DIR = 'samples/BEV_FOOTPRINT'
POINT_INSTANCE_DIR = 'instance/LIDAR_TOP'  # uint16 per point: 0 floor / ceiling, else the footprint file's 'id'
LIDAR_HEIGHT = 0.45         # m: a MID-360 on a small indoor robot
SIGMA = 0.02                # m range noise (the MID-360's 2 cm)
SCAN_DT = 0.5               # s between key frames
BASE_TIMESTAMP = 1700000000000000
FLOOR_PLAN_RES = 0.05      # m per pixel of maps/<location>-floor.png
# mean intensity per semantic id (0 none, 1..9 classes, 10 floor, 11 ceiling)
INTENSITY = np.array([0, 60, 90, 70, 50, 80, 110, 40, 150, 100, 30, 20], dtype=np.float64)


def _lidar_calibration() -> dict:
    quat = matrix_to_quat(np.eye(3))
    trans = np.array([0.0, 0.0, LIDAR_HEIGHT])
    return {'translation': trans, 'rotation': quat, 'lidar2ego': make_transform(trans, quat)}


def _scan(layout, scene, pose, frame, rng, n_points, sigma):
    """One scan at pose (x, y, yaw): the (N, 5) float32 cloud in the LIDAR frame and per-point instance ids."""
    ego2global = make_transform([pose[0], pose[1], 0.0], yaw_to_quat(pose[2]))
    dirs, line = mid360_pattern(frame, n_points)
    pts, sem, inst, kept = cast_points(scene, ego2global @ _lidar_calibration()['lidar2ego'], dirs, rng, sigma=sigma)
    intensity = np.clip(INTENSITY[sem] + rng.normal(0, 3.0, len(sem)), 0, 255)
    cloud = np.concatenate([pts, intensity[:, None], line[kept, None]], 1).astype(np.float32)
    return cloud, inst.astype(np.uint16)


def _room(idx, name, seed, scans, n_points, sigma, root):
    """Build room `idx`, write its scans and per-point instance ids; its SceneData and layout."""
    rng = np.random.default_rng([seed, idx, 26])
    layout = build_layout(rng)
    scene = layout.scene()
    poses = sensor_poses(rng, layout, scans)
    logfile = f'synth{seed}-indoor-{idx:04d}'
    stamps = (BASE_TIMESTAMP + idx * 10 ** 9 + np.round(np.arange(scans) * SCAN_DT * 1e6)).astype(np.int64)
    files = [file_name(logfile, LIDAR, ts) for ts in stamps]
    n_obj = len(layout.objects)
    num_lidar = np.zeros((scans, n_obj), np.int64)
    for k, pose in enumerate(poses):
        cloud, inst = _scan(layout, scene, pose, idx * 1000 + k, np.random.default_rng([seed, idx, k, 5]),
                            n_points, sigma)
        for rel, arr in ((files[k], cloud), (f'{POINT_INSTANCE_DIR}/{Path(files[k]).stem}.bin', inst)):
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            arr.tofile(root / rel)
        num_lidar[k] = np.bincount(inst, minlength=n_obj + 1)[1:]
    boxes = np.broadcast_to(np.stack([o.box for o in layout.objects]), (scans, n_obj, 7)).copy()
    pose = np.concatenate([poses, np.zeros((scans, 1))], 1)[:, None]
    sc = SceneData(
        name=name, location=f'indoor-{idx:04d}', logfile=logfile, timestamps=stamps,
        cam_timestamps=np.zeros((scans, 0), np.int64), ego_pose=pose, calib={LIDAR: _lidar_calibration()},
        cls=np.array([o.cls for o in layout.objects], np.int64), boxes=boxes,
        attrs=np.full((scans, n_obj), -1, np.int64), annotated=np.ones((scans, n_obj), bool), num_lidar=num_lidar,
        num_radar=np.zeros((scans, n_obj), np.int64), visibility=np.full((scans, n_obj), 4, np.int64),
        channels=(LIDAR,), description=f'indoor room {2 * layout.room[0]:.1f} x {2 * layout.room[1]:.1f} m '
                                       f'with a corridor, {n_obj} objects')
    sc.files = {LIDAR: files}
    return sc, layout


def _write_floor_plan(root: Path, location: str, layout) -> str:
    """maps/<location>-floor.png: the footprints of the room's instances (255) top-down, FLOOR_PLAN_RES m/px,
    row 0 = max y, the image's lower-left corner at (-hx - 1, -hy - 1) (the map record's semantic prior)."""
    hx, hy = layout.room
    x0, y0 = -hx - 1.0, -hy - 1.0
    w = int(np.ceil((2 * hx + 2) / FLOOR_PLAN_RES))
    h = int(np.ceil((2 * hy + 2 + CORRIDOR_WIDTH + 0.2) / FLOOR_PLAN_RES))
    img = np.zeros((h, w), np.uint8)
    rings = [np.round(np.stack([(np.array(r)[:, 0] - x0) / FLOOR_PLAN_RES,
                                h - 1 - (np.array(r)[:, 1] - y0) / FLOOR_PLAN_RES], 1)).astype(np.int32)
             for obj in layout.objects for r in footprint_rings(obj)]
    cv2.fillPoly(img, rings, 255)
    name = f'maps/{location}-floor.png'
    write_png(root / name, img)
    return name


def _indoor_categories(tab: dict) -> None:
    """Name the category records by the indoor classes (build_tables writes them in DETECTION_CLASSES order)."""
    cats = tab['category'][:len(INDOOR_CLASSES)]
    for rec, name in zip(cats, INDOOR_CLASSES):
        rec['name'], rec['description'] = name, f'synthetic indoor {name}'
    tab['category'] = cats


def _write_footprints(root: Path, tab: dict, rooms: list) -> int:
    """samples/BEV_FOOTPRINT/<instance token>.json per instance (global frame); returns the count."""
    layouts = [layout for _, layout in rooms]
    objects = [(i, obj) for layout in layouts for i, obj in enumerate(layout.objects)]
    if len(objects) != len(tab['instance']):
        raise RuntimeError(f'{len(tab["instance"])} instance records for {len(objects)} objects')
    out = root / FOOTPRINT_DIR
    out.mkdir(parents=True, exist_ok=True)
    for rec, (i, obj) in zip(tab['instance'], objects):
        doc = {'instance_token': rec['token'], 'category': INDOOR_CLASSES[obj.cls], 'id': i + 1, 'frame': 'global',
               'polygons': footprint_rings(obj), 'area': round(float(obj.footprint.area), 6)}
        (out / f'{rec["token"]}.json').write_text(json.dumps(doc, separators=(',', ':')))
    return len(objects)


def generate_indoor_world(out_dir, version: str = 'v1.0-mini', scenes: int = 4, samples_per_scene: int = 10,
                          seed: int = 0, scene_names=None, n_points: int = MID360_POINTS, sigma: float = SIGMA,
                          progress: bool = True, **ignored) -> Path:
    """Write DIR/<version>/*.json, DIR/samples/LIDAR_TOP/, DIR/samples/BEV_FOOTPRINT/, DIR/instance/LIDAR_TOP/;
    `scenes` rooms (`--rooms`) x `samples_per_scene` scans (`--scans-per-room`). Camera options
    (image_size, stereo, workers) passed by tools/create_data.py are ignored: the world has no camera."""
    if samples_per_scene < 1:
        raise ValueError(f'samples_per_scene (--scans-per-room) = {samples_per_scene}: need at least 1 scan per room')
    if len(INDOOR_CLASSES) > len(DETECTION_CLASSES):
        raise RuntimeError('the category table holds fewer records than the indoor classes')
    root = Path(out_dir)
    names = list(scene_names) if scene_names is not None else split_scene_names(version, scenes)
    start = time.time()
    rooms = [_room(i, name, seed, samples_per_scene, n_points, sigma, root) for i, name in enumerate(names)]
    map_files = {sc.location: _write_floor_plan(root, sc.location, layout) for sc, layout in rooms}
    tab = build_tables([sc for sc, _ in rooms], map_files, (0, 0), TokenFactory([seed, 2626]))
    _indoor_categories(tab)
    write_tables(tab, root / version)
    n_fp = _write_footprints(root, tab, rooms)
    meta = {'generator': 'bevstack.datasets.synthetic.indoor', 'world': 'indoor', 'seed': seed, 'scenes': names,
            'samples_per_scene': samples_per_scene, 'version': version, 'classes': list(INDOOR_CLASSES),
            'n_points': n_points, 'sigma': sigma, 'lidar_height': LIDAR_HEIGHT}
    (root / 'synthetic_world.json').write_text(json.dumps(meta, indent=1))
    if progress:
        print(f'indoor world: {len(names)} rooms x {samples_per_scene} scans, {n_fp} instances -> {root} '
              f'in {time.time() - start:.1f} s')
    return root
