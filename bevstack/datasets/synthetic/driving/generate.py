"""`generate_world`: write a synthetic world in the nuScenes layout that nuscenes-devkit loads."""
from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from bevstack.constants import CAMERAS, DETECTION_CLASSES, LIDAR, MAP_LOCATIONS

from ..core.rig import CAMERA_TIME_OFFSET, camera_calibration, lidar_calibration
from ..core.splits import split_scene_names  # noqa: F401 (re-exported)
from ..core.tables import SceneData, TokenFactory, attribute_index, build_tables, file_name, write_tables
from ..core.workers import worker_count
from . import classes as C
from .map_expansion import write_map, write_prior_mask
from .scene import make_scene
from .town import build_town

ANNOTATION_RANGE = 60.0   # m from the ego: agents beyond are not annotated (the eval uses <= 50 m)
KEYFRAME_DT = 0.5         # s (2 Hz)
BASE_TIMESTAMP = 1533000000000000  # µs, an August-2018 epoch like the real logs
LIDAR_AZ_RES, LIDAR_EL_RES = np.deg2rad(0.33), np.deg2rad(41.3 / 31)  # HDL-32E-like
LIDAR_RANGE = 70.0


def estimate_lidar_points(boxes: np.ndarray, sensor_xy: np.ndarray, sensor_z: float) -> np.ndarray:
    """Expected LiDAR returns on (N, 7) boxes from a sensor at (sensor_xy, sensor_z), ignoring
    occlusion: the box's cross-section seen from the sensor over the beam solid angle."""
    rel = boxes[:, :2] - sensor_xy
    dist = np.maximum(np.linalg.norm(rel, axis=1), 1.0)
    view = np.arctan2(rel[:, 1], rel[:, 0]) - boxes[:, 6]
    width = np.abs(boxes[:, 4] * np.sin(view)) + np.abs(boxes[:, 3] * np.cos(view))
    # only the part of the box above the lowest beam (-30 deg) is swept
    low_z = np.maximum(0.0, sensor_z - dist * np.tan(np.deg2rad(30.67)))
    height = np.clip(boxes[:, 5] - low_z, 0.0, None)
    n = width * height / (dist ** 2 * LIDAR_AZ_RES * LIDAR_EL_RES)
    n = np.where(dist < LIDAR_RANGE, np.floor(n), 0)
    return n.astype(np.int64)


def _scene_data(idx, name, town, rng, samples, n_agents, logfile):
    """Simulate one scene and gather its key-frame states (no sensor output yet)."""
    duration = (samples - 1) * KEYFRAME_DT
    ego, tracks = make_scene(town, rng, duration + 0.1, n_agents)
    key_t = np.arange(samples) * KEYFRAME_DT
    offsets = np.array([CAMERA_TIME_OFFSET[c] for c in CAMERAS])
    times = np.concatenate([key_t[:, None], key_t[:, None] + offsets[None]], axis=1)  # (M, 1+N)
    t0 = BASE_TIMESTAMP + idx * 10 ** 9
    ego_pose = np.zeros(times.shape + (3,))
    boxes, speed = [], []
    for k in range(samples):
        for c in range(times.shape[1]):
            xy, yaw, _ = ego.state_at(max(times[k, c], 0.0))
            ego_pose[k, c] = [xy[0, 0], xy[0, 1], yaw[0]]
        boxes.append(tracks.boxes_at(key_t[k]))
        speed.append(tracks.state_at(key_t[k])[2])
    boxes, speed = np.stack(boxes), np.stack(speed)   # (M, A, 7), (M, A)
    ego_xy = ego_pose[:, 0, :2]
    dist = np.linalg.norm(boxes[..., :2] - ego_xy[:, None], axis=-1)
    lidar_cal = lidar_calibration()
    heading = np.stack([np.cos(ego_pose[:, 0, 2]), np.sin(ego_pose[:, 0, 2])], -1)
    lidar_xy = ego_xy + heading * lidar_cal['translation'][0]  # the LiDAR sits 0.94 m ahead
    num_lidar = np.stack([estimate_lidar_points(boxes[k], lidar_xy[k], lidar_cal['translation'][2])
                          for k in range(samples)])
    is_vehicle = np.isin(np.array(DETECTION_CLASSES)[tracks.cls], list(C.VEHICLES | C.CYCLES))
    radar = np.round(5 * np.exp(-dist / 30.0))  # a few returns on near vehicles (no radar files)
    num_radar = np.where(is_vehicle[None] & (dist < 80.0), radar, 0).astype(np.int64)
    calib = {LIDAR: lidar_cal}
    cal_rng = np.random.default_rng([idx, 99])
    return SceneData(
        name=name, location=town.location, logfile=logfile,
        timestamps=(t0 + np.round(key_t * 1e6)).astype(np.int64),
        cam_timestamps=(t0 + np.round(times[:, 1:] * 1e6)).astype(np.int64),
        ego_pose=ego_pose, calib=calib, cls=tracks.cls, boxes=boxes,
        attrs=attribute_index(tracks.cls, tracks.moving, speed),
        annotated=dist < ANNOTATION_RANGE, num_lidar=num_lidar, num_radar=num_radar,
        visibility=np.full(dist.shape, 4, dtype=np.int64)), (ego, tracks, cal_rng)


def _simulate_scene(job):
    """One scene's tables data and simulation (a worker job; seeded per scene)."""
    idx, name, town, seed, samples, n_agents, size = job
    rng = np.random.default_rng([seed, idx, 1])
    logfile = f'synth{seed}-{idx:04d}-{town.location}'
    data, sim = _scene_data(idx, name, town, rng, samples, n_agents, logfile)
    for c in CAMERAS:
        data.calib[c] = camera_calibration(c, size, sim[2])
    for ch in (LIDAR,) + CAMERAS:
        stamps = data.timestamps if ch == LIDAR else data.cam_timestamps[:, CAMERAS.index(ch)]
        data.files[ch] = [file_name(logfile, ch, ts) for ts in stamps]
    return data, sim


def generate_world(out_dir, version: str = 'v1.0-mini', scenes: int = 10, samples_per_scene: int = 40,
                   image_size=(800, 450), seed: int = 0, with_depth: bool = False, render: bool = True,
                   agents_per_scene: int | None = None, scene_names=None, progress: bool = True,
                   workers: int | None = None, split: str = 'all', scene_offset: int = 0) -> Path:
    """Write DIR/<version>/*.json, DIR/maps/ and (with render) DIR/samples/; returns DIR.

    `workers`: processes for simulation and rendering (default: BEVSTACK_RENDER_WORKERS or all
    cores); the output does not depend on it.  `split`: only that split's scene names.
    `scene_offset`: scene i is simulated as scene number `scene_offset + i` (its agents, ego path,
    clock and map location; image noise and sun follow the position in this world), so a held-out
    world of the same towns (same `seed`) shares no scene with one of at most `scene_offset` scenes."""
    root = Path(out_dir)
    if scene_offset < 0:
        raise ValueError(f'scene_offset={scene_offset}: must be >= 0')
    names = list(scene_names) if scene_names is not None else split_scene_names(version, scenes, split)
    if samples_per_scene < 2:
        raise ValueError(f'samples_per_scene={samples_per_scene}: need at least 2 key frames per scene')
    width, height = (int(v) for v in image_size)
    n_agents = int(agents_per_scene) if agents_per_scene is not None else 50
    start = time.time()
    indices = [scene_offset + i for i in range(len(names))]
    locations = [MAP_LOCATIONS[idx % len(MAP_LOCATIONS)] for idx in indices]
    towns = {loc: build_town(loc, seed) for loc in dict.fromkeys(locations)}
    jobs = [(idx, name, towns[loc], seed, samples_per_scene, n_agents, (width, height))
            for idx, name, loc in zip(indices, names, locations)]
    n_proc = worker_count(len(jobs) // 4, workers)
    bar = dict(total=len(jobs), desc='simulate scenes', disable=not progress)
    if n_proc > 1:
        with mp.get_context('fork').Pool(n_proc) as pool:
            results = list(tqdm(pool.imap(_simulate_scene, jobs, chunksize=4), **bar))
    else:
        results = [_simulate_scene(job) for job in tqdm(jobs, **bar)]
    scene_data, sims = [r[0] for r in results], [r[1] for r in results]
    if render:
        from .render_world import render_scenes
        render_scenes(root, towns, scene_data, sims, (width, height), with_depth, progress, seed, workers)
    tokens = TokenFactory([seed, 12345])
    map_files = {}
    for loc, town in towns.items():
        write_map(town, root, TokenFactory([seed, MAP_LOCATIONS.index(loc), 555]))
        mask_name = f'maps/synthetic-{loc}-prior.png'
        write_prior_mask(town, root / mask_name)
        map_files[loc] = mask_name
    tables = build_tables(scene_data, map_files, (width, height), tokens)
    write_tables(tables, root / version)
    (root / 'synthetic_world.json').write_text(json.dumps({
        'generator': 'bevstack.datasets.synthetic', 'seed': seed, 'scenes': names,
        'samples_per_scene': samples_per_scene, 'image_size': [width, height], 'rendered': bool(render),
        'with_depth': bool(with_depth), 'agents_per_scene': n_agents, 'version': version,
        'scene_offset': int(scene_offset)}, indent=1))
    if progress:
        print(f'synthetic world: {len(names)} scenes x {samples_per_scene} samples -> {root} '
              f'in {time.time() - start:.1f} s')
    return root
