"""``python tools/create_data.py kitti_indoor --root R``: a folder of real scans in the KITTI object format ->
the nuScenes-layout tables IndoorBEVDataset reads (issue 26), so a user's own recordings train the same model.

Input (``R/`` or ``R/training/``): ``velodyne/<id>.bin`` (N x 4 float32: x, y, z, intensity in the LiDAR
frame), ``label_2/<id>.txt`` (KITTI: type, truncated, occluded, alpha, bbox (4), dimensions h w l, location
x y z of the bottom-face centre in the rectified camera frame, rotation_y [, score]; ``DontCare`` skipped),
optional ``calib/<id>.txt`` (``R0_rect``, ``Tr_velo_to_cam``; without it the camera sits at the LiDAR origin
with KITTI's axes, ``geometry.KITTI_CAM_TO_LIDAR``) and ``ImageSets/{train,val}.txt``.
Output (``--out``, default R): ``v1.0-kitti/*.json`` (one identity pose per scan, so LiDAR = global),
``splits.json`` (``kitti_train``, ``kitti_val``), and per box ``samples/BEV_FOOTPRINT/<instance>.json`` = its
rotated rectangle, so ``footprint='polygon'`` and ``footprint='box'`` give the same masks. The scans are not
copied: ``sample_data.filename`` points at them relative to the output root.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from typing import Dict, List, Optional, Tuple

import numpy as np

from bevstack.constants import LIDAR
from bevstack.geometry import KITTI_CAM_TO_LIDAR, box_corners, kitti_boxes_to_lidar, points_in_boxes, yaw_to_quat

from .errors import DataError
from .transforms.lidar_loading import read_points

VERSION = 'v1.0-kitti'
SPLITS = {'kitti_train': 'kitti-train', 'kitti_val': 'kitti-val'}  # split -> its one scene
LABEL_FIELDS = 15  # + an optional score
FRAME_US = 100_000  # 10 Hz scans (ours: KITTI object frames carry no time)


def _token(*parts) -> str:
    return hashlib.md5(':'.join(map(str, parts)).encode()).hexdigest()


def parse_label_file(path: str) -> Tuple[List[str], np.ndarray]:
    """Object types and (G, 14) floats of a ``label_2`` file; a bad line names the file, line and field."""
    names, rows = [], []
    with open(path) as f:
        for no, line in enumerate(f, 1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) not in (LABEL_FIELDS, LABEL_FIELDS + 1):
                raise DataError(f'{path}:{no}: a KITTI label line has {LABEL_FIELDS} fields (type truncated occluded '
                                f'alpha bbox(4) h w l x y z rotation_y [score]), got {len(fields)}: {line.strip()!r}')
            if fields[0] == 'DontCare':
                continue
            try:
                vals = [float(v) for v in fields[1:LABEL_FIELDS]]
            except ValueError:
                bad = next(v for v in fields[1:LABEL_FIELDS] if not _is_float(v))
                raise DataError(f'{path}:{no}: field {fields.index(bad) + 1} ({bad!r}) is not a number') from None
            if not np.isfinite(vals).all() or min(vals[7:10]) <= 0:
                raise DataError(f'{path}:{no}: dimensions h w l must be finite and > 0 and all values finite, got '
                                f'h w l = {vals[7:10]}')
            names.append(fields[0])
            rows.append(vals)
    return names, np.asarray(rows, np.float64).reshape(-1, LABEL_FIELDS - 1)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def parse_calib(path: str) -> np.ndarray:
    """4x4 rectified camera -> LiDAR: inv(Tr_velo_to_cam) @ inv(R0_rect) of a KITTI calib file."""
    mats: Dict[str, np.ndarray] = {}
    with open(path) as f:
        for no, line in enumerate(f, 1):
            if ':' not in line:
                continue
            key, vals = line.split(':', 1)
            try:
                mats[key.strip()] = np.array([float(v) for v in vals.split()])
            except ValueError:
                raise DataError(f'{path}:{no}: {key.strip()} holds a value that is not a number') from None
    for key, n in (('R0_rect', 9), ('Tr_velo_to_cam', 12)):
        if key not in mats or mats[key].size != n:
            raise DataError(f'{path}: needs {key} with {n} numbers (KITTI calib), got '
                            f'{None if key not in mats else mats[key].size}; fix the file or remove calib/')
    rect, velo2cam = np.eye(4), np.eye(4)
    rect[:3, :3] = mats['R0_rect'].reshape(3, 3)
    velo2cam[:3] = mats['Tr_velo_to_cam'].reshape(3, 4)
    return np.linalg.inv(velo2cam) @ np.linalg.inv(rect)


def _layout(root: str) -> str:
    for base in (os.path.join(root, 'training'), root):
        if os.path.isdir(os.path.join(base, 'velodyne')) and os.path.isdir(os.path.join(base, 'label_2')):
            return base
    raise DataError(f'{root}: expected velodyne/ and label_2/ (KITTI object format) in it or in {root}/training')


def _split_ids(root: str, base: str, ids: List[str], val_fraction: float) -> Dict[str, List[str]]:
    for folder in (os.path.join(base, 'ImageSets'), os.path.join(root, 'ImageSets')):
        files = {s: os.path.join(folder, f'{s}.txt') for s in ('train', 'val')}
        if all(os.path.isfile(p) for p in files.values()):
            out = {}
            for s, p in files.items():
                with open(p) as f:
                    want = [w.strip() for w in f if w.strip()]
                unknown = sorted(set(want) - set(ids))
                if unknown:
                    raise DataError(f'{p}: ids {unknown[:5]} have no velodyne/<id>.bin')
                out[f'kitti_{s}'] = want
            return out
    n_val = int(math.ceil(val_fraction * len(ids))) if len(ids) > 1 else 0  # the last scans (ours)
    return {'kitti_train': ids[:len(ids) - n_val], 'kitti_val': ids[len(ids) - n_val:]}


def _check_scan(path: str) -> None:
    size = os.path.getsize(path)
    if size % 16:
        raise DataError(f'{path}: {size} bytes is no multiple of the KITTI point stride, 4 float32 (16 bytes)')


def convert_kitti_indoor(root: str, out: Optional[str] = None, version: str = VERSION, val_fraction: float = 0.2,
                         progress: bool = True) -> str:
    """Write the tables, splits and box footprints of the KITTI-format folder ``root`` into ``out``."""
    root = os.path.abspath(root)
    out = os.path.abspath(out or root)
    base = _layout(root)
    ids = sorted(os.path.splitext(n)[0] for n in os.listdir(os.path.join(base, 'velodyne')) if n.endswith('.bin'))
    if not ids:
        raise DataError(f'{base}/velodyne holds no .bin scan')
    has_calib = os.path.isdir(os.path.join(base, 'calib'))
    splits = _split_ids(root, base, ids, val_fraction)
    tab: Dict[str, list] = {k: [] for k in ('scene', 'sample', 'sample_data', 'ego_pose', 'sample_annotation',
                                            'instance', 'category', 'sensor', 'calibrated_sensor', 'log', 'map')}
    sensor, calib = _token('sensor', LIDAR), _token('calibrated_sensor', LIDAR)
    tab['sensor'].append(dict(token=sensor, channel=LIDAR, modality='lidar'))
    tab['calibrated_sensor'].append(dict(token=calib, sensor_token=sensor, translation=[0.0, 0.0, 0.0],
                                         rotation=[1.0, 0.0, 0.0, 0.0], camera_intrinsic=[]))
    cats: Dict[str, str] = {}
    fp_dir = os.path.join(out, 'samples', 'BEV_FOOTPRINT')
    os.makedirs(fp_dir, exist_ok=True)
    n_boxes, order = 0, {fid: i for i, fid in enumerate(ids)}
    for split, frames in splits.items():
        scene = _token('scene', SPLITS[split])
        samples = [_token('sample', i) for i in frames]
        tab['scene'].append(dict(token=scene, name=SPLITS[split], description=f'KITTI-format scans of {split}',
                                 log_token='', nbr_samples=len(frames), first_sample_token=samples[0] if frames else '',
                                 last_sample_token=samples[-1] if frames else ''))
        for k, (fid, sample) in enumerate(zip(frames, samples)):
            scan = os.path.join(base, 'velodyne', f'{fid}.bin')
            label = os.path.join(base, 'label_2', f'{fid}.txt')
            _check_scan(scan)
            if not os.path.isfile(label):
                raise DataError(f'{scan} has no label file {label}: add one (empty when the scan shows no object)')
            cam2lidar = parse_calib(os.path.join(base, 'calib', f'{fid}.txt')) if has_calib else KITTI_CAM_TO_LIDAR
            names, vals = parse_label_file(label)
            boxes = kitti_boxes_to_lidar(vals[:, 10:13], vals[:, 7:10], vals[:, 13], cam2lidar)
            t = order[fid] * FRAME_US
            link = lambda j: samples[j] if 0 <= j < len(samples) else ''  # noqa: E731
            tab['sample'].append(dict(token=sample, timestamp=t, scene_token=scene, prev=link(k - 1), next=link(k + 1)))
            pose = _token('ego_pose', fid)
            tab['ego_pose'].append(dict(token=pose, timestamp=t, translation=[0.0, 0.0, 0.0],
                                        rotation=[1.0, 0.0, 0.0, 0.0]))
            tab['sample_data'].append(dict(
                token=_token('sample_data', fid), sample_token=sample, ego_pose_token=pose,
                calibrated_sensor_token=calib, timestamp=t, fileformat='bin', is_key_frame=True, height=0, width=0,
                filename=os.path.relpath(scan, out), prev='', next=''))
            hits = points_in_boxes(read_points(scan, 4)[:, :3].astype(np.float64), boxes)
            _annotations(tab, cats, fp_dir, fid, sample, names, boxes, hits.sum(0))
            n_boxes += len(boxes)
        if progress:
            print(f'kitti_indoor: {split}: {len(frames)} scans')
    _write(out, version, tab, splits)
    if progress:
        print(f'kitti_indoor: {len(ids)} scans, {n_boxes} boxes, categories {sorted(cats)} -> {out}/{version} '
              "(IndoorBEVDataset(version=..., split='kitti_train'), LoadLidarPoints(load_dim=4))")
    return out


def _annotations(tab, cats, fp_dir, fid, sample, names, boxes, num_points) -> None:
    quats = yaw_to_quat(boxes[:, 6])
    rings = box_corners(boxes)[:, :4, :2] if len(boxes) else np.zeros((0, 4, 2))
    for j, (name, box, quat, ring, n) in enumerate(zip(names, boxes, quats, rings, num_points)):  # one scan's records
        if name not in cats:
            cats[name] = _token('category', name)
            tab['category'].append(dict(token=cats[name], name=name, description=f'KITTI type {name}'))
        inst, ann = _token('instance', fid, j), _token('sample_annotation', fid, j)
        tab['instance'].append(dict(token=inst, category_token=cats[name], nbr_annotations=1,
                                    first_annotation_token=ann, last_annotation_token=ann))
        tab['sample_annotation'].append(dict(
            token=ann, sample_token=sample, instance_token=inst, visibility_token='', attribute_tokens=[],
            translation=box[:3].tolist(), size=box[3:6].tolist(), rotation=quat.tolist(), prev='', next='',
            num_lidar_pts=int(n), num_radar_pts=0))
        with open(os.path.join(fp_dir, f'{inst}.json'), 'w') as f:
            json.dump(dict(instance_token=inst, category=name, frame='global', polygons=[ring.tolist()],
                           area=float(box[3] * box[4])), f)


def _write(out: str, version: str, tab: Dict[str, list], splits: Dict[str, List[str]]) -> None:
    folder = os.path.join(out, version)
    os.makedirs(folder, exist_ok=True)
    for name, rows in tab.items():
        with open(os.path.join(folder, f'{name}.json'), 'w') as f:
            json.dump(rows, f)
    with open(os.path.join(folder, 'splits.json'), 'w') as f:
        json.dump({s: [SPLITS[s]] for s in splits}, f, indent=1)
