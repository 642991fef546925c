"""IndoorBEVDataset: LIDAR_TOP key frames of the indoor world (or any nuScenes-layout LiDAR set) with their
boxes in the LiDAR frame, class indices and instance tokens (whose ``samples/BEV_FOOTPRINT/<token>.json``
``LoadFootprints`` reads), read from the tables without the devkit; ``lidar_collate`` batches the samples."""
from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Sequence

import numpy as np
from torch.utils.data import Dataset

from bevstack.constants import LIDAR
from bevstack.geometry import BOX_DIM, boxes_transform, invert_transform, make_transform, quat_to_yaw
from bevstack.registry import DATASETS

from .errors import DataError
from .nuscenes_dataset import split_scenes
from .synthetic.indoor.objects import INDOOR_CLASSES
from .transforms import Compose

# nuScenes' filter_eval_boxes: a GT box needs at least one LiDAR (or radar) point in its scan
MIN_LIDAR_POINTS = 1

TABLES = ('scene', 'sample', 'sample_data', 'sensor', 'calibrated_sensor', 'ego_pose', 'sample_annotation',
          'instance', 'category')


def _tables(root: str, version: str) -> Dict[str, List[dict]]:
    out = {}
    for name in TABLES:
        path = os.path.join(root, version, f'{name}.json')
        if not os.path.isfile(path):
            raise FileNotFoundError(f'{path} does not exist: generate the indoor world with `python '
                                    f'tools/create_data.py synthetic --world indoor --out {root}`')
        with open(path) as f:
            out[name] = json.load(f)
    return out


def check_classes(classes: Sequence[str], known: Sequence[str], where: str) -> None:
    unknown = [c for c in classes if c not in known]
    if unknown:
        raise DataError(f'IndoorBEVDataset classes {unknown} are not categories of {where}; valid: {sorted(known)}')


def _boxes(anns: List[dict], global2lidar: np.ndarray) -> np.ndarray:
    """(G, 9) boxes x, y, z, w, l, h, yaw, 0, 0 in the LiDAR frame from annotation records."""
    boxes = np.zeros((len(anns), BOX_DIM))
    if anns:
        boxes[:, :3] = [a['translation'] for a in anns]
        boxes[:, 3:6] = [a['size'] for a in anns]  # nuScenes size = (w, l, h)
        boxes[:, 6] = quat_to_yaw(np.array([a['rotation'] for a in anns]))
    return boxes_transform(boxes, global2lidar)


def _seen(anns: List[dict], min_points: int, where: str) -> List[dict]:
    """The annotations with at least ``min_points`` LiDAR points; a negative count (unknown) is an error."""
    if min_points <= 0:
        return anns
    unknown = [a['token'] for a in anns if int(a.get('num_lidar_pts', -1)) < 0]
    if unknown:
        raise DataError(f'{where}: {len(unknown)} annotations (first {unknown[0]}) have no num_lidar_pts count; '
                        'rebuild the tables (tools/create_data.py) or set the dataset\'s min_lidar_points=0')
    return [a for a in anns if a['num_lidar_pts'] >= min_points]


def indoor_records(root: str, version: str, split: str, classes: Sequence[str],
                   min_lidar_points: int = MIN_LIDAR_POINTS) -> List[Dict[str, Any]]:
    """One record per LIDAR_TOP key frame of ``split`` (scene, then time order); annotations with fewer than
    ``min_lidar_points`` LiDAR points are left out."""
    tab = _tables(root, version)
    cats = {c['token']: c['name'] for c in tab['category']}
    check_classes(classes, list(cats.values()), f'{root}/{version}/category.json')
    cls_of = {i['token']: cats[i['category_token']] for i in tab['instance']}
    scenes = {s['token']: s for s in tab['scene']}
    wanted = set(split_scenes(root, version, split))
    samples = {s['token']: s for s in tab['sample']}
    sensors = {s['token']: s['channel'] for s in tab['sensor']}
    calib = {c['token']: c for c in tab['calibrated_sensor']}
    poses = {p['token']: p for p in tab['ego_pose']}
    anns: Dict[str, List[dict]] = {}
    for a in _seen(tab['sample_annotation'], min_lidar_points, f'{root}/{version}/sample_annotation.json'):
        if cls_of[a['instance_token']] in classes:
            anns.setdefault(a['sample_token'], []).append(a)
    records = []
    for sd in tab['sample_data']:
        cal = calib[sd['calibrated_sensor_token']]
        scene = scenes[samples[sd['sample_token']]['scene_token']]
        if not sd['is_key_frame'] or sensors[cal['sensor_token']] != LIDAR or scene['name'] not in wanted:
            continue
        pose = poses[sd['ego_pose_token']]
        lidar2global = make_transform(pose['translation'], pose['rotation']) @ make_transform(
            cal['translation'], cal['rotation'])
        own = anns.get(sd['sample_token'], [])
        records.append(dict(
            token=sd['sample_token'], scene_token=scene['token'], scene_name=scene['name'],
            timestamp=int(sd['timestamp']), lidar_path=sd['filename'], lidar2global=lidar2global,
            gt_boxes=_boxes(own, invert_transform(lidar2global)),
            gt_labels=np.array([classes.index(cls_of[a['instance_token']]) for a in own], np.int64),
            instance_tokens=np.array([a['instance_token'] for a in own], dtype=object)))
    records.sort(key=lambda r: (r['scene_name'], r['timestamp']))
    if not records:
        raise DataError(f'split {split!r} of {root}/{version} has no {LIDAR} key frame; its scenes are '
                        f'{sorted(s["name"] for s in scenes.values())[:12]}')
    return records


def lidar_collate(samples: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Per-sample tensors (points, gt_boxes, gt_labels, gt_masks) as lists; ``metas`` the meta dicts."""
    if not samples:
        raise ValueError('lidar_collate: got an empty list of samples')
    batch: Dict[str, Any] = {}
    for key in ('points', 'gt_boxes', 'gt_labels', 'gt_masks'):
        have = [key in s for s in samples]
        if any(have) and not all(have):
            raise KeyError(f"lidar_collate: key '{key}' is missing from some samples; all samples of a batch "
                           'must come from the same pipeline')
        if all(have):
            batch[key] = [s[key] for s in samples]
    batch['metas'] = [s['meta'] for s in samples]
    return batch


@DATASETS.register_module()
class IndoorBEVDataset(Dataset):
    """LIDAR_TOP key frames of ``split`` through ``pipeline`` (LoadLidarPoints, LoadFootprints, the
    augmentations, RasterizeFootprints, FormatLidarSample). ``classes`` must be categories of the tables;
    annotations of other categories are left out, and so are those with fewer than ``min_lidar_points`` points
    in their scan: nuScenes' detection evaluation drops GT boxes that no LiDAR or radar point hit (the devkit's
    ``filter_eval_boxes``), and mmdet3d trains on the same set (``valid_flag``). 0 keeps every annotation."""

    collate_fn = staticmethod(lidar_collate)

    def __init__(self, data_root: str, version: str = 'v1.0-mini', split: str = 'mini_train',
                 pipeline: Sequence[Any] = (), classes: Sequence[str] = INDOOR_CLASSES, test_mode: bool = False,
                 min_lidar_points: int = MIN_LIDAR_POINTS):
        self.data_root, self.version, self.split, self.test_mode = str(data_root), version, split, test_mode
        self.CLASSES = tuple(classes)
        self.infos = indoor_records(self.data_root, version, split, self.CLASSES, int(min_lidar_points))
        self.pipeline = Compose(pipeline)

    def __len__(self) -> int:
        return len(self.infos)

    def get_results(self, idx: int) -> Dict[str, Any]:
        rec = self.infos[idx]
        return dict(rec, gt_boxes=rec['gt_boxes'].copy(), sample_idx=idx, data_root=self.data_root,
                    test_mode=self.test_mode, bev_aug=np.eye(4))

    def __getitem__(self, idx: int) -> Dict[str, Any]:
        return self.pipeline(self.get_results(idx))

    def __repr__(self) -> str:
        return (f'IndoorBEVDataset(data_root={self.data_root!r}, version={self.version!r}, split={self.split!r}, '
                f'samples={len(self)}, classes={len(self.CLASSES)})')
