"""Info cache: one record per nuScenes key frame (ego-frame GT, cameras, trajectories).

Built in one pass over the devkit (``NuScenes(version, dataroot)``) for real or synthetic
roots, stored as one ``.npz`` read with ``allow_pickle=False`` (no code runs on load): a JSON
header (dataroot, version, table fingerprint, per-record scalars and matrices) plus the
per-box arrays concatenated with offsets.  Format: docs/datasets.md.
"""
from __future__ import annotations

import json
import os
import time
from typing import Dict, List, Optional, Tuple

import numpy as np

from bevstack.constants import ATTRIBUTES, CAMERAS, CATEGORY_TO_DETECTION, DETECTION_CLASSES, LIDAR
from bevstack.geometry import (boxes_transform, camera_ego2img, invert_transform,
                               make_transform, quat_to_yaw, transform_points)

from .errors import DataError
from .file_io import corrupt_json_error

FORMAT_VERSION = 2  # 2: matrices as arrays, header as UTF-8 bytes
FUT_STEPS, PAST_STEPS = 12, 4  # 6 s and 2 s at the 2 Hz key-frame rate
TABLES = ('attribute', 'calibrated_sensor', 'category', 'ego_pose', 'instance', 'log', 'map',
          'sample', 'sample_annotation', 'sample_data', 'scene', 'sensor', 'visibility')
# per-box arrays of a record, stored concatenated over records: name -> (dtype, trailing shape)
BOX_ARRAYS = {
    'gt_boxes': (np.float64, (9,)), 'gt_labels': (np.int64, ()), 'gt_attrs': (np.int64, ()),
    'num_lidar_pts': (np.int64, ()), 'num_radar_pts': (np.int64, ()),
    'valid_flag': (np.bool_, ()), 'velocity_valid': (np.bool_, ()),
    'gt_fut_traj': (np.float64, (FUT_STEPS, 2)), 'gt_fut_mask': (np.bool_, (FUT_STEPS,)),
    'gt_past_traj': (np.float64, (PAST_STEPS, 2)), 'gt_past_mask': (np.bool_, (PAST_STEPS,)),
}
MATRIX_KEYS = ('ego2global', 'lidar2ego')
CAM_MATRIX_KEYS = ('intrinsic', 'cam2ego', 'cam_ego2global', 'ego2img', 'lidar2img')
HOW_TO_CREATE = ('create a synthetic world with `python tools/create_data.py synthetic --out DIR`'
                 ' or download nuScenes (https://www.nuscenes.org/download) into the dataroot')


class InfoCacheMismatch(DataError):
    """The cache was built for another dataroot/version, or its tables changed since."""


# ----------------------------------------------------------------------------- tables
def check_tables(dataroot: str, version: str) -> None:
    """Raise :class:`DataError` naming the missing table files and how to create them."""
    table_dir = os.path.join(dataroot, version)
    if not os.path.isdir(table_dir):
        raise DataError(f'no nuScenes tables at {table_dir} (dataroot {dataroot!r}, version '
                        f'{version!r}): {HOW_TO_CREATE}')
    missing = [f'{t}.json' for t in TABLES if not os.path.isfile(os.path.join(table_dir, f'{t}.json'))]
    if missing:
        raise DataError(f'{table_dir} lacks the nuScenes table(s) {missing}: {HOW_TO_CREATE}')


def open_devkit(dataroot: str, version: str, verbose: bool = False):
    """``NuScenes(version, dataroot)``; a table that is not valid JSON is named (DataError)."""
    from nuscenes.nuscenes import NuScenes
    try:
        return NuScenes(version=version, dataroot=dataroot, verbose=verbose)
    except ValueError as err:  # json.JSONDecodeError of one of the tables, which the devkit does not name
        bad = corrupt_json_error([os.path.join(dataroot, version, f'{t}.json') for t in TABLES],
                                 f'regenerate the world (`python tools/create_data.py synthetic --out '
                                 f'{dataroot} --version {version}`) or re-download {version} from '
                                 f'https://www.nuscenes.org/download')
        if bad is None:
            raise
        raise bad from err


def table_fingerprint(dataroot: str, version: str) -> Dict[str, List[int]]:
    """{table: [size in bytes, mtime in ns]} of the 13 table files (detects edited tables)."""
    out = {}
    for t in TABLES:
        st = os.stat(os.path.join(dataroot, version, f'{t}.json'))
        out[t] = [int(st.st_size), int(st.st_mtime_ns)]
    return out


def default_info_path(dataroot: str, version: str, out_dir: Optional[str] = None) -> str:
    return os.path.join(out_dir or dataroot, f'bevstack_infos_{version}.npz')


# ----------------------------------------------------------------------------- building
def _pose(nusc, sd: dict) -> Tuple[np.ndarray, np.ndarray]:
    """(sensor2ego, ego2global) 4x4 of a sample_data record."""
    cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
    pose = nusc.get('ego_pose', sd['ego_pose_token'])
    return (make_transform(cs['translation'], cs['rotation']),
            make_transform(pose['translation'], pose['rotation']))


def _camera_infos(nusc, sample: dict, ego2global: np.ndarray, lidar2ego: np.ndarray) -> dict:
    cams = {}
    for name in CAMERAS:
        if name not in sample['data']:
            continue
        sd = nusc.get('sample_data', sample['data'][name])
        cam2ego, cam_ego2global = _pose(nusc, sd)
        intrinsic = np.asarray(nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
                               ['camera_intrinsic'], dtype=np.float64)
        # key-frame ego -> global -> the camera's own ego pose -> camera -> pixels
        ego2img = camera_ego2img(intrinsic, cam2ego) @ invert_transform(cam_ego2global) @ ego2global
        cams[name] = dict(token=sd['token'], data_path=sd['filename'], width=int(sd['width']),
                          height=int(sd['height']), timestamp=int(sd['timestamp']),
                          intrinsic=intrinsic, cam2ego=cam2ego, cam_ego2global=cam_ego2global,
                          ego2img=ego2img, lidar2img=ego2img @ lidar2ego)
    return cams


def _box_infos(nusc, sample: dict, ego2global: np.ndarray) -> dict:
    """Ego-frame GT boxes and labels of one sample (arrays, one row per annotation)."""
    anns = [nusc.get('sample_annotation', t) for t in sample['anns']]
    n = len(anns)
    glob = np.zeros((n, 9))
    if n:
        glob[:, :3] = [a['translation'] for a in anns]
        glob[:, 3:6] = [a['size'] for a in anns]  # w, l, h
        glob[:, 6] = quat_to_yaw(np.array([a['rotation'] for a in anns]))
        glob[:, 7:9] = np.array([nusc.box_velocity(a['token']) for a in anns])[:, :2]
    velocity_valid = ~np.isnan(glob[:, 7:9]).any(axis=1)
    glob[~velocity_valid, 7:9] = 0.0
    names = [CATEGORY_TO_DETECTION.get(a['category_name'], a['category_name']) for a in anns]
    attr_names = [nusc.get('attribute', a['attribute_tokens'][0])['name']
                  if a['attribute_tokens'] else '' for a in anns]
    lidar = np.array([a['num_lidar_pts'] for a in anns], dtype=np.int64)
    radar = np.array([a['num_radar_pts'] for a in anns], dtype=np.int64)
    return dict(
        gt_boxes=boxes_transform(glob, invert_transform(ego2global)),
        gt_names=names,
        gt_labels=np.array([DETECTION_CLASSES.index(c) if c in DETECTION_CLASSES else -1
                            for c in names], dtype=np.int64),
        gt_attrs=np.array([ATTRIBUTES.index(a) if a in ATTRIBUTES else -1 for a in attr_names],
                          dtype=np.int64),
        num_lidar_pts=lidar, num_radar_pts=radar, valid_flag=(lidar + radar) > 0,
        velocity_valid=velocity_valid, instance_tokens=[a['instance_token'] for a in anns],
        _translation=glob[:, :3].copy())


def _scene_trajectories(records: List[dict]) -> None:
    """Fill gt_fut/past_traj and masks of a scene's records (ordered by time), vectorised:
    an instance's position at key frame f + k is its annotation in that frame, if any."""
    frame = np.concatenate([np.full(len(r['instance_tokens']), r['frame_idx']) for r in records])
    tokens = np.concatenate([np.asarray(r['instance_tokens'], dtype=str) for r in records]
                            ) if frame.size else np.empty(0, dtype=str)
    pos = np.concatenate([r['_translation'] for r in records]) if frame.size else np.zeros((0, 3))
    uniq, inst = np.unique(tokens, return_inverse=True)
    n_frames = len(records)
    table = np.full((len(uniq), n_frames + FUT_STEPS + PAST_STEPS + 1, 3), np.nan)
    table[inst, frame + PAST_STEPS] = pos  # padded by PAST_STEPS before, FUT_STEPS after
    start = 0
    for rec in records:
        n = len(rec['instance_tokens'])
        idx, cur = inst[start:start + n], frame[start:start + n] + PAST_STEPS
        g2e = invert_transform(rec['ego2global'])
        for key, offsets in (('fut', np.arange(1, FUT_STEPS + 1)),
                             ('past', np.arange(-PAST_STEPS, 0))):
            pts = table[idx[:, None], cur[:, None] + offsets[None]]  # (n, T, 3) global
            mask = ~np.isnan(pts[..., 0])
            here = transform_points(g2e, pos[start:start + n])[:, None, :2]
            ego = transform_points(g2e, np.nan_to_num(pts).reshape(-1, 3)).reshape(pts.shape)
            traj = np.where(mask[..., None], ego[..., :2] - here, 0.0)
            rec[f'gt_{key}_traj'], rec[f'gt_{key}_mask'] = traj, mask
        start += n
        del rec['_translation']


def build_infos(nusc, verbose: bool = True) -> List[dict]:
    """All key frames of a loaded ``NuScenes`` as info records, ordered by scene name then time."""
    from tqdm import tqdm
    bar = tqdm(total=len(nusc.sample), desc='info cache', unit='sample', disable=not verbose)
    infos = []
    for scene in sorted(nusc.scene, key=lambda s: s['name']):
        location = nusc.get('log', scene['log_token'])['location']
        records, token = [], scene['first_sample_token']
        while token:
            sample = nusc.get('sample', token)
            if LIDAR not in sample['data']:
                raise DataError(f'sample {token} of scene {scene["name"]} has no {LIDAR} key '
                                f'frame: its ego pose defines the ego frame of every box')
            lidar_sd = nusc.get('sample_data', sample['data'][LIDAR])
            lidar2ego, ego2global = _pose(nusc, lidar_sd)
            rec = dict(token=sample['token'], scene_token=scene['token'], scene_name=scene['name'],
                       timestamp=int(sample['timestamp']), prev=sample['prev'],
                       next=sample['next'], frame_idx=len(records), location=location,
                       ego2global=ego2global, lidar2ego=lidar2ego,
                       lidar_path=lidar_sd['filename'],
                       cams=_camera_infos(nusc, sample, ego2global, lidar2ego))
            rec.update(_box_infos(nusc, sample, ego2global))
            records.append(rec)
            token = sample['next']
            bar.update(1)
        _scene_trajectories(records)
        infos.extend(records)
    bar.close()
    return infos


# ----------------------------------------------------------------------------- storage
def _jsonable_record(rec: dict) -> dict:
    """A record without its arrays (boxes, matrices): tokens, names, paths, sizes."""
    out = {k: v for k, v in rec.items() if k not in BOX_ARRAYS and k not in MATRIX_KEYS}
    out['cams'] = {name: {k: v for k, v in cam.items() if k not in CAM_MATRIX_KEYS}
                   for name, cam in rec['cams'].items()}
    out['gt_names'] = [str(n) for n in rec['gt_names']]
    out['instance_tokens'] = [str(t) for t in rec['instance_tokens']]
    return out


def _concat(parts: List[np.ndarray], dtype, tail: tuple) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros((0,) + tail, dtype)


def save_info_cache(path: str, infos: List[dict], dataroot: str, version: str,
                    fingerprint: Dict[str, List[int]]) -> str:
    """Write ``infos`` to ``path`` (.npz, no pickles) with the root/version/fingerprint header.

    Arrays are stored as arrays (per-box rows and camera matrices concatenated over records,
    with offsets); the rest is a UTF-8 JSON header.
    """
    header = dict(format_version=FORMAT_VERSION, dataroot=os.path.realpath(dataroot),
                  version=version, fingerprint=fingerprint, created=time.time(),
                  records=[_jsonable_record(r) for r in infos])
    counts = [len(r['gt_boxes']) for r in infos]
    arrays = {'box_offsets': np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)}
    for key, (dtype, tail) in BOX_ARRAYS.items():
        arrays[key] = _concat([np.asarray(r[key], dtype).reshape((-1,) + tail) for r in infos],
                              dtype, tail)
    for key in MATRIX_KEYS:
        arrays[key] = _concat([np.asarray(r[key], np.float64)[None] for r in infos],
                              np.float64, (4, 4))
    cams = [cam for r in infos for cam in r['cams'].values()]  # record order, then JSON order
    for key in CAM_MATRIX_KEYS:
        tail = (3, 3) if key == 'intrinsic' else (4, 4)
        arrays[f'cam_{key}'] = _concat([np.asarray(c[key], np.float64)[None] for c in cams],
                                       np.float64, tail)
    blob = np.frombuffer(json.dumps(header).encode('utf-8'), dtype=np.uint8)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = f'{path}.tmp.npz'
    np.savez_compressed(tmp, header=blob, **arrays)
    os.replace(tmp, path)  # atomic: a killed build never leaves a half-written cache
    return path


def _read(path: str) -> Tuple[dict, Dict[str, np.ndarray]]:
    if not os.path.isfile(path):
        raise DataError(f'info cache {path} does not exist; build it with `python '
                        f'tools/create_data.py nuscenes --dataroot D --version V`')
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        header = json.loads(arrays.pop('header').tobytes().decode('utf-8'))
    except Exception as err:  # truncated zip, missing header, bad JSON, pickled arrays
        raise DataError(f'info cache {path} is unreadable ({type(err).__name__}: {err}); '
                        f'delete it and rebuild with `python tools/create_data.py nuscenes`') from err
    if header.get('format_version') != FORMAT_VERSION:
        raise InfoCacheMismatch(f'info cache {path} has format {header.get("format_version")}, '
                                f'this bevstack reads {FORMAT_VERSION}; rebuild it')
    return header, arrays


def check_cache_matches(header: dict, path: str, dataroot: Optional[str], version: Optional[str],
                        check_fingerprint: bool = True) -> None:
    """Refuse a cache built for another root/version or from tables that changed since."""
    rebuild = (f'rebuild it with `python tools/create_data.py nuscenes --dataroot {dataroot} '
               f'--version {version or header["version"]}`')
    if version is not None and header['version'] != version:
        raise InfoCacheMismatch(f'info cache {path} was built for version {header["version"]!r}, '
                                f'not {version!r}; {rebuild}')
    if dataroot is not None and header['dataroot'] != os.path.realpath(dataroot):
        raise InfoCacheMismatch(f'info cache {path} was built for dataroot {header["dataroot"]!r}'
                                f', not {os.path.realpath(dataroot)!r}; {rebuild}')
    if check_fingerprint and dataroot is not None:
        now = table_fingerprint(dataroot, header['version'])
        changed = sorted(t for t in TABLES if header['fingerprint'].get(t) != now[t])
        if changed:
            raise InfoCacheMismatch(f'info cache {path} is stale: table(s) {changed} of '
                                    f'{dataroot}/{header["version"]} changed since it was built; '
                                    f'{rebuild}')


def _attach_arrays(records: List[dict], arrays: Dict[str, np.ndarray]) -> List[dict]:
    """Put the stored arrays back into the JSON records (views into the loaded arrays)."""
    offsets, cam_i = arrays['box_offsets'], 0
    for i, rec in enumerate(records):
        for key in MATRIX_KEYS:
            rec[key] = arrays[key][i]
        for cam in rec['cams'].values():
            for key in CAM_MATRIX_KEYS:
                cam[key] = arrays[f'cam_{key}'][cam_i]
            cam_i += 1
        rec['gt_names'] = np.asarray(rec['gt_names'], dtype=str)
        rec['instance_tokens'] = np.asarray(rec['instance_tokens'], dtype=str)
        for key in BOX_ARRAYS:
            rec[key] = arrays[key][offsets[i]:offsets[i + 1]]
    return records


def load_info_cache(path: str, dataroot: Optional[str] = None, version: Optional[str] = None,
                    check_fingerprint: bool = True) -> Tuple[List[dict], dict]:
    """(infos, header) of a cache; with ``dataroot``/``version`` given, refuse a mismatch."""
    header, arrays = _read(path)
    check_cache_matches(header, path, dataroot, version, check_fingerprint)
    return _attach_arrays(header.pop('records'), arrays), header


def create_info_cache(dataroot: str, version: str, out_dir: Optional[str] = None, nusc=None,
                      verbose: bool = True) -> str:
    """Build the info cache of ``dataroot``/``version`` in one devkit pass; returns its path
    (``<out_dir or dataroot>/bevstack_infos_<version>.npz``)."""
    check_tables(dataroot, version)
    if nusc is None:
        nusc = open_devkit(dataroot, version, verbose)
    fingerprint = table_fingerprint(dataroot, version)
    infos = build_infos(nusc, verbose=verbose)
    path = save_info_cache(default_info_path(dataroot, version, out_dir), infos, dataroot,
                           version, fingerprint)
    if verbose:
        print(f'info cache: {len(infos)} key frames, '
              f'{sum(len(r["gt_boxes"]) for r in infos)} boxes -> {path}')
    return path
