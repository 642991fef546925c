"""`generate_offroad_world`: off-road scenes in the nuScenes layout with a rectified stereo pair,
left GT depth, drivability labels (0 background, 1 road, 2 semi-road, 255 ignore) and a
MID-360-like LIDAR_TOP.  Odd-numbered scenes are flat (no non-drivable patches)."""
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

from ..core.camera import pixel_rays
from ..core.images import aux_name, depth_to_mm, write_png
from ..core.lidar_patterns import cast_points, mid360_pattern
from ..core.render import render_view
from ..core.rig import STEREO_BASELINE, STEREO_CAMERAS, matrix_to_quat, stereo_rig
from ..core.splits import split_scene_names
from ..core.tables import SceneData, TokenFactory, build_tables, file_name, write_tables
from ..core.workers import worker_count
from .terrain import BACKGROUND, IGNORE, INTENSITY, PALETTE, ROAD, SEMI_ROAD, build_terrain

KEYFRAME_DT = 0.5          # s (2 Hz)
SPEED = 1.5                # m/s along the track
LABEL_RANGE = 40.0         # m: terrain farther than this is labelled 255 (ignore)
LIDAR_HEIGHT = 1.4         # m above the base
# the pair 1.2 m up, tilted 4 deg up, 90 deg FOV: the label balance comes near the seed's 80 / 15 / 5
STEREO_MOUNT = dict(height=1.2, fov_deg=90.0, pitch_deg=-4.0)
BASE_TIMESTAMP = 1600000000000000
_STATE = {}


def subsets(n_scenes: int) -> dict:
    """Scene positions of the two subsets: 'nondrivable' (even) and 'flat' (odd)."""
    return {'nondrivable': list(range(0, n_scenes, 2)), 'flat': list(range(1, n_scenes, 2))}


def _lidar_calibration() -> dict:
    quat = matrix_to_quat(np.eye(3))
    trans = np.array([0.0, 0.0, LIDAR_HEIGHT])
    return {'translation': trans, 'rotation': quat, 'lidar2ego': make_transform(trans, quat)}


def _scene_data(idx, name, seed, samples, size, baseline, stereo):
    rng = np.random.default_rng([seed, idx, 21])
    flat = idx % 2 == 1
    length = (samples - 1) * KEYFRAME_DT * SPEED
    terrain = build_terrain(rng, length, flat)
    x = 2.0 + np.arange(samples) * KEYFRAME_DT * SPEED
    y, yaw = terrain.track.centre(x), terrain.track.heading(x)
    pose = np.stack([x, y, yaw, terrain.field.height(x, y)], 1)
    rig = stereo_rig(size, baseline=baseline, **STEREO_MOUNT)
    cams = STEREO_CAMERAS if stereo else STEREO_CAMERAS[:1]
    location = f'offroad-{idx:04d}'
    logfile = f'synth{seed}-offroad-{idx:04d}'
    t0 = BASE_TIMESTAMP + idx * 10 ** 9
    stamps = (t0 + np.round(np.arange(samples) * KEYFRAME_DT * 1e6)).astype(np.int64)
    channels = (LIDAR,) + cams
    sc = SceneData(
        name=name, location=location, logfile=logfile, timestamps=stamps,
        cam_timestamps=np.repeat(stamps[:, None], len(cams), 1),  # a synchronised pair
        ego_pose=np.repeat(pose[:, None], len(channels), 1), calib={LIDAR: _lidar_calibration(), **{c: rig[c] for c in cams}},
        cls=np.zeros(0, np.int64), boxes=np.zeros((samples, 0, 7)), attrs=np.zeros((samples, 0), np.int64),
        annotated=np.zeros((samples, 0), bool), num_lidar=np.zeros((samples, 0), np.int64),
        num_radar=np.zeros((samples, 0), np.int64), visibility=np.zeros((samples, 0), np.int64),
        channels=channels, description=('flat' if flat else 'nondrivable') + f' off-road track, {len(terrain.patches)} patches')
    sc.files = {ch: [file_name(logfile, ch, ts) for ts in stamps] for ch in channels}
    return sc, terrain


def _labels(terrain, view, cam2global, intrinsic, size):
    """Drivability label image of a rendered view: terrain nodes' labels, solids and sky background,
    terrain beyond LABEL_RANGE ignored."""
    rays = pixel_rays(intrinsic, *size)
    depth = view['depth'].ravel()
    pts = cam2global[:3, 3] + (rays * depth[:, None]) @ cam2global[:3, :3].T
    ground = (view['instance'].ravel() == 0) & view['hit'].ravel()
    lab = np.full(depth.shape, BACKGROUND, dtype=np.uint8)
    lab[ground] = terrain.field.lookup(terrain.label, pts[ground, 0], pts[ground, 1])
    lab[ground & (depth > LABEL_RANGE)] = IGNORE
    return lab.reshape(size[1], size[0])


def _render_sample(job):
    s, k = job
    sc, terrain = _STATE['scenes'][s]
    root, size, seed = _STATE['root'], _STATE['size'], _STATE['seed']
    rng = np.random.default_rng([seed, s, k, 5])
    pose = sc.ego_pose[k, 0]
    ego2global = make_transform([pose[0], pose[1], pose[3]], yaw_to_quat(pose[2]))
    sun = _STATE['sun'][s]
    counts = np.zeros(3, np.int64)
    gain = rng.uniform(0.9, 1.1)  # one exposure for the synchronised pair
    for ch in sc.channels[1:]:
        cal = sc.calib[ch]
        cam2global = ego2global @ cal['cam2ego']
        view = render_view(terrain.scene, cam2global, cal['intrinsic'], size, PALETTE, sun, rng, gain=gain)
        fname = sc.files[ch][k]
        path = root / fname
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), view['rgb'][:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        if ch == STEREO_CAMERAS[0]:
            lab = _labels(terrain, view, cam2global, cal['intrinsic'], size)
            counts = np.bincount(lab.ravel(), minlength=256)[[BACKGROUND, ROAD, SEMI_ROAD]]
            write_png(root / aux_name(fname, 'depth'), depth_to_mm(view['depth']))
            write_png(root / aux_name(fname, 'label'), lab)
            write_png(root / aux_name(fname, 'semantic'), view['semantic'])
    dirs, line = mid360_pattern(s * 1000 + k)
    lidar2global = ego2global @ sc.calib[LIDAR]['lidar2ego']
    pts, sem, _, kept = cast_points(terrain.scene, lidar2global, dirs, rng)
    intensity = np.clip(INTENSITY[sem] + rng.normal(0, 2.0, len(sem)), 0, 255)
    cloud = np.concatenate([pts, intensity[:, None], line[kept, None]], 1).astype(np.float32)
    path = root / sc.files[LIDAR][k]
    path.parent.mkdir(parents=True, exist_ok=True)
    cloud.tofile(path)
    return counts


def _write_label_map(root: Path, sc: SceneData, terrain) -> str:
    """maps/<location>-labels.png: the scene's drivability labels top-down (0.1 m/px, row 0 = max y)."""
    name = f'maps/{sc.location}-labels.png'
    img = terrain.label.T[::-1]
    write_png(root / name, np.where(img == ROAD, 255, np.where(img == SEMI_ROAD, 128, 0)).astype(np.uint8))
    return name


def generate_offroad_world(out_dir, version: str = 'v1.0-mini', scenes: int = 4, samples_per_scene: int = 20,
                           image_size=(640, 480), seed: int = 0, stereo: bool = True,
                           baseline: float = STEREO_BASELINE, scene_names=None, progress: bool = True,
                           workers: int | None = None) -> Path:
    """Write DIR/<version>/*.json, DIR/samples/, DIR/depth/, DIR/label/, DIR/semantic/, DIR/maps/;
    prints the label class balance; returns DIR."""
    root = Path(out_dir)
    if samples_per_scene < 2:
        raise ValueError(f'samples_per_scene={samples_per_scene}: need at least 2 key frames per scene')
    names = list(scene_names) if scene_names is not None else split_scene_names(version, scenes)
    size = tuple(int(v) for v in image_size)
    start = time.time()
    data = [_scene_data(i, name, seed, samples_per_scene, size, baseline, stereo) for i, name in enumerate(names)]
    sun_rng = np.random.default_rng([seed, 23])
    suns = []
    for _ in data:
        az, el = sun_rng.uniform(-np.pi, np.pi), sun_rng.uniform(0.5, 1.1)
        suns.append(np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
    _STATE.update(scenes=data, root=root, size=size, seed=seed, sun=suns)
    jobs = [(s, k) for s in range(len(data)) for k in range(samples_per_scene)]
    n_proc = worker_count(len(jobs), workers)
    counts = np.zeros(3, np.int64)
    try:
        bar = dict(total=len(jobs), desc='render off-road key frames', disable=not progress)
        if n_proc > 1:
            with mp.get_context('fork').Pool(n_proc) as pool:
                for c in tqdm(pool.imap_unordered(_render_sample, jobs, chunksize=2), **bar):
                    counts += c
        else:
            for c in tqdm(map(_render_sample, jobs), **bar):
                counts += c
    finally:
        _STATE.clear()
    map_files = {sc.location: _write_label_map(root, sc, terrain) for sc, terrain in data}
    write_tables(build_tables([sc for sc, _ in data], map_files, size, TokenFactory([seed, 4242])), root / version)
    balance = counts / max(counts.sum(), 1)
    meta = {'generator': 'bevstack.datasets.synthetic.offroad', 'world': 'offroad', 'seed': seed, 'scenes': names,
            'samples_per_scene': samples_per_scene, 'image_size': list(size), 'stereo': bool(stereo),
            'baseline': float(baseline), 'version': version,
            'subsets': {k: [names[i] for i in v] for k, v in subsets(len(names)).items()},
            'class_balance': {'background': float(balance[0]), 'road': float(balance[1]),
                              'semi_road': float(balance[2])}}
    (root / 'synthetic_world.json').write_text(json.dumps(meta, indent=1))
    if progress:
        print(f'off-road world: {len(names)} scenes x {samples_per_scene} samples -> {root} in '
              f'{time.time() - start:.1f} s; label balance background / road / semi-road = '
              f'{100 * balance[0]:.1f} / {100 * balance[1]:.1f} / {100 * balance[2]:.1f} % (target 80 / 15 / 5)')
    return root
