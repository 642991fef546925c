"""The 13 tables of the nuScenes schema from simulated scenes (tokens, prev/next links, files)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bevstack.constants import ATTRIBUTES, CAMERAS, DETECTION_CLASSES, LIDAR
from bevstack.geometry import yaw_to_quat

# Detection class -> the nuScenes general category written to category.json for it.
CLASS_CATEGORY = {
    'car': 'vehicle.car', 'truck': 'vehicle.truck', 'bus': 'vehicle.bus.rigid',
    'trailer': 'vehicle.trailer', 'construction_vehicle': 'vehicle.construction',
    'pedestrian': 'human.pedestrian.adult', 'motorcycle': 'vehicle.motorcycle',
    'bicycle': 'vehicle.bicycle', 'traffic_cone': 'movable_object.trafficcone',
    'barrier': 'movable_object.barrier',
}

VEHICLES = {'car', 'truck', 'bus', 'trailer', 'construction_vehicle'}
CYCLES = {'motorcycle', 'bicycle'}

VISIBILITY_LEVELS = (('1', 'v0-40', 'visibility of whole object is between 0 and 40%'),
                     ('2', 'v40-60', 'visibility of whole object is between 40 and 60%'),
                     ('3', 'v60-80', 'visibility of whole object is between 60 and 80%'),
                     ('4', 'v80-100', 'visibility of whole object is between 80 and 100%'))
TABLES = ('attribute', 'calibrated_sensor', 'category', 'ego_pose', 'instance', 'log', 'map', 'sample',
          'sample_annotation', 'sample_data', 'scene', 'sensor', 'visibility')


class TokenFactory:
    """32-hex-digit tokens drawn from a seeded generator (reproducible, collision-free in practice)."""

    def __init__(self, seed):
        self._rng = np.random.default_rng(seed)
        self._pool, self._next = [], 0

    def __call__(self) -> str:
        if self._next >= len(self._pool):
            raw = self._rng.bytes(16 * 4096).hex()
            self._pool = [raw[k:k + 32] for k in range(0, len(raw), 32)]
            self._next = 0
        self._next += 1
        return self._pool[self._next - 1]


@dataclass
class SceneData:
    """Everything the tables need about one simulated scene (global frame, key frames only)."""

    name: str
    location: str
    logfile: str
    timestamps: np.ndarray        # (M,) µs of the LiDAR key frames
    cam_timestamps: np.ndarray    # (M, N_cam) µs
    ego_pose: np.ndarray          # (M, 1 + N_cam, 3 or 4) x, y, yaw[, z] at the lidar / each camera time
    calib: dict                   # channel -> calibration dict (see rig.py)
    cls: np.ndarray               # (A,)
    boxes: np.ndarray             # (M, A, 7)
    attrs: np.ndarray             # (M, A) attribute index or -1
    annotated: np.ndarray         # (M, A) bool
    num_lidar: np.ndarray         # (M, A) int
    num_radar: np.ndarray         # (M, A) int
    visibility: np.ndarray        # (M, A) int 1..4
    files: dict = field(default_factory=dict)  # channel -> list of M relative file names
    channels: tuple = (LIDAR,) + CAMERAS  # the key-frame LiDAR first, then the cameras in cam_timestamps order
    description: str = ''                # scene.description ('' -> 'synthetic drive in <location>')


def attribute_index(cls: np.ndarray, moving_agent: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Attribute per box, consistent with its motion (indices into constants.ATTRIBUTES, -1 none)."""
    names = np.array(DETECTION_CLASSES)[cls]
    out = np.full(speed.shape, -1, dtype=np.int64)
    is_vehicle = np.isin(names, list(VEHICLES))[None]
    is_cycle = np.isin(names, list(CYCLES))[None]
    is_ped = (names == 'pedestrian')[None]
    mv = moving_agent[None]
    idx = {name: ATTRIBUTES.index(name) for name in ATTRIBUTES}
    out = np.where(is_vehicle & ~mv, idx['vehicle.parked'], out)
    out = np.where(is_vehicle & mv, np.where(speed > 0.3, idx['vehicle.moving'], idx['vehicle.stopped']), out)
    out = np.where(is_cycle, np.where(mv, idx['cycle.with_rider'], idx['cycle.without_rider']), out)
    out = np.where(is_ped, np.where(speed > 0.2, idx['pedestrian.moving'], idx['pedestrian.standing']), out)
    return out


def file_name(logfile: str, channel: str, timestamp: int) -> str:
    ext = '.pcd.bin' if channel == LIDAR else '.jpg'
    return f'samples/{channel}/{logfile}__{channel}__{int(timestamp)}{ext}'


def _pose_record(tok, timestamp, xyy) -> dict:
    q = yaw_to_quat(xyy[2])
    z = float(xyy[3]) if len(xyy) > 3 else 0.0
    return {'token': tok, 'timestamp': int(timestamp), 'rotation': [float(v) for v in q],
            'translation': [float(xyy[0]), float(xyy[1]), z]}


def build_tables(scenes: list, map_files: dict, image_size: tuple, tokens: TokenFactory) -> dict:
    """All 13 tables as lists of records.  `map_files`: location -> mask file name."""
    tab = {name: [] for name in TABLES}
    cat_tok, attr_tok = {}, {}
    for name in DETECTION_CLASSES:
        cat_tok[name] = tokens()
        tab['category'].append({'token': cat_tok[name], 'name': CLASS_CATEGORY[name],
                                'description': f'synthetic {name}'})
    for name in ATTRIBUTES:
        attr_tok[name] = tokens()
        tab['attribute'].append({'token': attr_tok[name], 'name': name, 'description': name})
    for tok, level, desc in VISIBILITY_LEVELS:
        tab['visibility'].append({'token': tok, 'level': level, 'description': desc})
    channels = tuple(dict.fromkeys(ch for sc in scenes for ch in sc.channels)) if scenes else (LIDAR,) + CAMERAS
    sensor_tok = {}
    for ch in channels:
        sensor_tok[ch] = tokens()
        tab['sensor'].append({'token': sensor_tok[ch], 'channel': ch,
                              'modality': 'lidar' if ch == LIDAR else 'camera'})
    map_logs = {loc: [] for loc in map_files}
    for sc in scenes:
        log_tok = tokens()
        map_logs[sc.location].append(log_tok)
        tab['log'].append({'token': log_tok, 'logfile': sc.logfile, 'vehicle': 'synthetic-ego',
                           'date_captured': '2018-08-01', 'location': sc.location})
        _add_scene(tab, sc, log_tok, sensor_tok, cat_tok, attr_tok, image_size, tokens)
    for loc, fname in map_files.items():
        if map_logs[loc]:
            tab['map'].append({'token': tokens(), 'log_tokens': map_logs[loc],
                               'category': 'semantic_prior', 'filename': fname})
    return tab


def _add_scene(tab, sc: SceneData, log_tok, sensor_tok, cat_tok, attr_tok, image_size, tokens):
    channels = sc.channels
    n_samples = len(sc.timestamps)
    calib_tok = {}
    for ch in channels:
        calib_tok[ch] = tokens()
        cal = sc.calib[ch]
        rec = {'token': calib_tok[ch], 'sensor_token': sensor_tok[ch],
               'translation': [float(v) for v in cal['translation']],
               'rotation': [float(v) for v in cal['rotation']],
               'camera_intrinsic': [] if ch == LIDAR else [[float(v) for v in r] for r in cal['intrinsic']]}
        tab['calibrated_sensor'].append(rec)
    scene_tok = tokens()
    sample_toks = [tokens() for _ in range(n_samples)]
    for k in range(n_samples):
        tab['sample'].append({'token': sample_toks[k], 'timestamp': int(sc.timestamps[k]),
                              'prev': sample_toks[k - 1] if k else '',
                              'next': sample_toks[k + 1] if k + 1 < n_samples else '',
                              'scene_token': scene_tok})
    for c, ch in enumerate(channels):
        sd_toks = [tokens() for _ in range(n_samples)]
        for k in range(n_samples):
            ts = sc.timestamps[k] if c == 0 else sc.cam_timestamps[k, c - 1]
            pose_tok = tokens()
            tab['ego_pose'].append(_pose_record(pose_tok, ts, sc.ego_pose[k, c]))
            is_cam = ch != LIDAR
            tab['sample_data'].append({
                'token': sd_toks[k], 'sample_token': sample_toks[k], 'ego_pose_token': pose_tok,
                'calibrated_sensor_token': calib_tok[ch], 'timestamp': int(ts),
                'fileformat': 'jpg' if is_cam else 'pcd', 'is_key_frame': True,
                'height': int(image_size[1]) if is_cam else 0, 'width': int(image_size[0]) if is_cam else 0,
                'filename': sc.files[ch][k], 'prev': sd_toks[k - 1] if k else '',
                'next': sd_toks[k + 1] if k + 1 < n_samples else ''})
    _add_annotations(tab, sc, sample_toks, cat_tok, attr_tok, tokens)
    tab['scene'].append({'token': scene_tok, 'log_token': log_tok, 'nbr_samples': n_samples,
                         'first_sample_token': sample_toks[0], 'last_sample_token': sample_toks[-1],
                         'name': sc.name, 'description': sc.description or f'synthetic drive in {sc.location}'})


def _add_annotations(tab, sc: SceneData, sample_toks, cat_tok, attr_tok, tokens):
    quats = yaw_to_quat(sc.boxes[..., 6])  # (M, A, 4)
    attr_names = [attr_tok[name] for name in ATTRIBUTES]
    for a in np.nonzero(sc.annotated.any(axis=0))[0]:
        frames = np.nonzero(sc.annotated[:, a])[0]
        inst_tok = tokens()
        ann_toks = [tokens() for _ in frames]
        for n, k in enumerate(frames):
            box = sc.boxes[k, a]
            attr = sc.attrs[k, a]
            tab['sample_annotation'].append({
                'token': ann_toks[n], 'sample_token': sample_toks[k], 'instance_token': inst_tok,
                'visibility_token': str(int(sc.visibility[k, a])),
                'attribute_tokens': [attr_names[attr]] if attr >= 0 else [],
                'translation': [float(box[0]), float(box[1]), float(box[2])],
                'size': [float(box[3]), float(box[4]), float(box[5])],
                'rotation': [float(v) for v in quats[k, a]],
                'prev': ann_toks[n - 1] if n else '', 'next': ann_toks[n + 1] if n + 1 < len(frames) else '',
                'num_lidar_pts': int(sc.num_lidar[k, a]), 'num_radar_pts': int(sc.num_radar[k, a])})
        tab['instance'].append({'token': inst_tok, 'category_token': cat_tok[DETECTION_CLASSES[sc.cls[a]]],
                                'nbr_annotations': len(frames), 'first_annotation_token': ann_toks[0],
                                'last_annotation_token': ann_toks[-1]})


def write_tables(tab: dict, table_dir: Path) -> None:
    table_dir.mkdir(parents=True, exist_ok=True)
    for name in TABLES:
        # json.dumps without indent uses the C encoder (json.dump(indent=...) falls back to Python)
        (table_dir / f'{name}.json').write_text(json.dumps(tab[name], separators=(',', ':')))
