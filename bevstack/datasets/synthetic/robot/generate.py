"""`generate_robot_world`: ground-robot trajectories in industrial / urban / natural environments,
in the nuScenes layout, with the seed-000 rig (4 pinhole cameras, 90 deg FOV, yaw 0/90/180/270,
0.6 m up) and a MID-360-like LIDAR_TOP; per camera and key frame RGB, z-depth (16-bit PNG, mm),
raw semantic ids and instance ids; poses at 2 Hz.

Splits follow seed 000 Sec. III-D per environment kind: the first environments hold the train
trajectories (their last trajectory goes to test: the *in train* rows), one environment is
val-only and one test-only (the *not in train* rows).  synthetic_world.json lists them."""
from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from bevstack.constants import LIDAR
from bevstack.geometry import make_transform, yaw_to_quat

from ..core.images import aux_name, depth_to_mm, write_png
from ..core.lidar_patterns import cast_points, mid360_pattern
from ..core.render import render_view
from ..core.rig import ROBOT_CAMERAS, matrix_to_quat, robot_rig
from ..core.tables import SceneData, TokenFactory, build_tables, file_name, write_tables
from ..core.workers import worker_count
from .classes import INTENSITY, PALETTE, cluster_lut, write_class_map
from .environment import CORRIDOR, HALF, KINDS, build_environment

KEYFRAME_DT = 0.5      # s (2 Hz)
SPEED = 1.0            # m/s
LIDAR_HEIGHT = 0.75    # m above the base
BASE_TIMESTAMP = 1650000000000000
_STATE = {}


def environment_roles(n_envs: int) -> list:
    """Role of each environment of one kind: 'train' for all but the last two, then 'val', 'test'."""
    if n_envs < 3:
        raise ValueError(f'envs_per_kind={n_envs}: need at least 3 (train environments, one val-only, one test-only)')
    return ['train'] * (n_envs - 2) + ['val', 'test']


def _path(t: int, samples: int):
    """Key-frame poses (x, y, yaw) of trajectory t: along the corridor, alternating direction."""
    length = (samples - 1) * KEYFRAME_DT * SPEED
    speed = SPEED if length <= 2 * HALF - 8 else (2 * HALF - 8) / ((samples - 1) * KEYFRAME_DT)
    s = np.arange(samples) * KEYFRAME_DT * speed
    direction = 1.0 if t % 2 == 0 else -1.0
    start = -direction * min(HALF - 4, max(2.0, s[-1] / 2 + 1.0 + t))
    x = start + direction * s
    y = (0.5 if t % 4 < 2 else -0.5) * (CORRIDOR - 0.6) + 0.15 * np.sin(0.3 * x + t)
    yaw = np.arctan(0.045 * np.cos(0.3 * x + t)) + (0.0 if direction > 0 else np.pi)  # along dy/dx
    return np.stack([x, y, yaw], 1)


def _lidar_calibration() -> dict:
    quat, trans = matrix_to_quat(np.eye(3)), np.array([0.0, 0.0, LIDAR_HEIGHT])
    return {'translation': trans, 'rotation': quat, 'lidar2ego': make_transform(trans, quat)}


def _scene_data(env, name, t, samples, size, seed, idx, split):
    xyy = _path(t, samples)
    pose = np.concatenate([xyy, env.field.height(xyy[:, 0], xyy[:, 1])[:, None]], 1)
    rig = robot_rig(size)
    channels = (LIDAR,) + ROBOT_CAMERAS
    logfile = f'synth{seed}-robot-{name}'
    stamps = (BASE_TIMESTAMP + idx * 10 ** 9 + np.round(np.arange(samples) * KEYFRAME_DT * 1e6)).astype(np.int64)
    m = samples
    sc = SceneData(
        name=name, location=env.name, logfile=logfile, timestamps=stamps,
        cam_timestamps=np.repeat(stamps[:, None], len(ROBOT_CAMERAS), 1),  # a synchronised rig
        ego_pose=np.repeat(pose[:, None], len(channels), 1), calib={LIDAR: _lidar_calibration(), **rig},
        cls=np.zeros(0, np.int64), boxes=np.zeros((m, 0, 7)), attrs=np.zeros((m, 0), np.int64),
        annotated=np.zeros((m, 0), bool), num_lidar=np.zeros((m, 0), np.int64), num_radar=np.zeros((m, 0), np.int64),
        visibility=np.zeros((m, 0), np.int64), channels=channels,
        description=f'{env.kind} environment {env.name}, trajectory {t}, split {split}')
    sc.files = {ch: [file_name(logfile, ch, ts) for ts in stamps] for ch in channels}
    return sc


def _render_sample(job):
    s, k = job
    sc, env = _STATE['scenes'][s]
    root, size, seed, with_lidar = _STATE['root'], _STATE['size'], _STATE['seed'], _STATE['lidar']
    rng = np.random.default_rng([seed, s, k, 5])
    pose = sc.ego_pose[k, 0]
    ego2global = make_transform([pose[0], pose[1], pose[3]], yaw_to_quat(pose[2]))
    gain = rng.uniform(0.9, 1.1)
    for ch in ROBOT_CAMERAS:
        cal = sc.calib[ch]
        view = render_view(env.scene, ego2global @ cal['cam2ego'], cal['intrinsic'], size, PALETTE, _STATE['sun'],
                           rng, max_depth=60.0, gain=gain)
        fname = sc.files[ch][k]
        (root / fname).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(root / fname), view['rgb'][:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        write_png(root / aux_name(fname, 'depth'), depth_to_mm(view['depth']))
        write_png(root / aux_name(fname, 'semantic'), view['semantic'])
        write_png(root / aux_name(fname, 'instance'), view['instance'].astype(np.uint16))
    if with_lidar:
        dirs, line = mid360_pattern(s * 1000 + k, n_points=_STATE['lidar_points'])
        pts, sem, _, kept = cast_points(env.scene, ego2global @ sc.calib[LIDAR]['lidar2ego'], dirs, rng)
        intensity = np.clip(INTENSITY[sem] + rng.normal(0, 2.0, len(sem)), 0, 255)
        cloud = np.concatenate([pts, intensity[:, None], line[kept, None]], 1).astype(np.float32)
        path = root / sc.files[LIDAR][k]
        path.parent.mkdir(parents=True, exist_ok=True)
        cloud.tofile(path)
    return 1


def _write_map(root: Path, env) -> str:
    """maps/robot-<env>-clusters.png: the terrain's navigability cluster (x 40 gray levels) top-down."""
    name = f'maps/robot-{env.name}-clusters.png'
    clusters = cluster_lut()[env.field.semantic]
    write_png(root / name, np.where(clusters == 255, 0, 40 + 40 * clusters.astype(np.int64)).T[::-1].astype(np.uint8))
    return name


def _plan(environments, envs_per_kind, trajectories):
    """(kind, env index, env name, role, trajectory, split) for every trajectory."""
    if trajectories < 2:
        raise ValueError(f'trajectories={trajectories}: need at least 2 per environment (train environments '
                         'put their last one in test, for the in-train rows)')
    bad = [k for k in environments if k not in KINDS]
    if bad or not environments:
        raise ValueError(f'--environments {list(environments)}: expected one or more of {KINDS}')
    out = []
    for kind in environments:
        for e, role in enumerate(environment_roles(envs_per_kind)):
            for t in range(trajectories):
                split = role if role != 'train' else ('test' if t == trajectories - 1 else 'train')
                out.append((kind, e, f'{kind}-{e:02d}', role, t, split))
    return out


def generate_robot_world(out_dir, version: str = 'v1.0-mini', environments=KINDS, envs_per_kind: int = 4,
                         trajectories: int = 2, samples_per_scene: int = 20, image_size=(320, 240), seed: int = 0,
                         lidar: bool = True, lidar_points: int = 20000, progress: bool = True,
                         workers: int | None = None) -> Path:
    """Write DIR/<version>/*.json (+ splits.json: train / val / test scene names), samples/, depth/, semantic/, instance/, maps/, class_map.json and
    synthetic_world.json (splits, environments, table / bridge positions); returns DIR."""
    root = Path(out_dir)
    if samples_per_scene < 2:
        raise ValueError(f'samples_per_scene={samples_per_scene}: need at least 2 key frames per trajectory')
    size = tuple(int(v) for v in image_size)
    start = time.time()
    plan = _plan(tuple(environments), envs_per_kind, trajectories)
    envs = {}
    for kind, e, env_name, _role, _t, _split in plan:
        if env_name not in envs:
            envs[env_name] = build_environment(env_name, kind, np.random.default_rng([seed, KINDS.index(kind), e, 7]))
    data = []
    for idx, (kind, e, env_name, role, t, split) in enumerate(plan):
        name = f'{env_name}-traj{t}'
        data.append((_scene_data(envs[env_name], name, t, samples_per_scene, size, seed, idx, split), envs[env_name]))
    sun = np.array([0.4, 0.3, 0.87])
    _STATE.update(scenes=data, root=root, size=size, seed=seed, sun=sun / np.linalg.norm(sun), lidar=lidar,
                  lidar_points=lidar_points)
    jobs = [(s, k) for s in range(len(data)) for k in range(samples_per_scene)]
    n_proc = worker_count(len(jobs), workers)
    try:
        bar = dict(total=len(jobs), desc='render robot key frames', disable=not progress)
        if n_proc > 1:
            with mp.get_context('fork').Pool(n_proc) as pool:
                for _ in tqdm(pool.imap_unordered(_render_sample, jobs, chunksize=1), **bar):
                    pass
        else:
            for _ in tqdm(map(_render_sample, jobs), **bar):
                pass
    finally:
        _STATE.clear()
    map_files = {name: _write_map(root, env) for name, env in envs.items()}
    scenes = [sc for sc, _ in data]
    if not lidar:
        for sc in scenes:
            sc.channels = ROBOT_CAMERAS
            sc.ego_pose = sc.ego_pose[:, 1:]
    write_tables(build_tables(scenes, map_files, size, TokenFactory([seed, 2424])), root / version)
    write_class_map(root)
    meta = {'generator': 'bevstack.datasets.synthetic.robot', 'world': 'robot', 'seed': seed, 'version': version,
            'samples_per_scene': samples_per_scene, 'image_size': list(size), 'lidar': bool(lidar),
            'camera_height': float(robot_rig(size)[ROBOT_CAMERAS[0]]['translation'][2]),
            'splits': {s: [f'{p[2]}-traj{p[4]}' for p in plan if p[5] == s] for s in ('train', 'val', 'test')},
            'scene_environment': {f'{p[2]}-traj{p[4]}': p[2] for p in plan},
            'environments': {name: {'kind': env.kind, 'role': environment_roles(envs_per_kind)[int(name[-2:])],
                                    'tables': env.tables, 'bridges': env.bridges} for name, env in envs.items()},
            'class_map': 'class_map.json'}
    (root / 'synthetic_world.json').write_text(json.dumps(meta, indent=1))
    (root / version / 'splits.json').write_text(json.dumps(meta['splits']))  # NuScenesDataset's custom splits
    if progress:
        print(f'robot world: {len(data)} trajectories x {samples_per_scene} key frames in {len(envs)} environments '
              f'-> {root} in {time.time() - start:.1f} s')
    return root
