"""OffroadSegDataset: key frames of the off-road world's left stereo camera for drivable-region
segmentation (labels 0 background, 1 road, 2 semi-road, 255 ignore), read from the nuScenes tables.

Each record carries the image, right image, label and GT depth paths, the intrinsics, the stereo
baseline and the scene's subset (``flat`` / ``nondrivable``). ``label_counts`` counts the label
pixels of a split once and caches them beside the data (the ENet class weights).
"""
from __future__ import annotations

import json
import os
from typing import Any, Dict, List, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from bevstack.registry import DATASETS

from .errors import DataError
from .file_io import read_png
from .nuscenes_dataset import split_scenes
from .synthetic.core.images import aux_name
from .transforms import Compose

LEFT, RIGHT = 'CAM_STEREO_LEFT', 'CAM_STEREO_RIGHT'
DRIVABLE_CLASSES = ('background', 'road', 'semi_road')
STACKED = ('img', 'gt_seg', 'depth', 'intrinsic')


def _table(root: str, version: str, name: str) -> List[dict]:
    path = os.path.join(root, version, f'{name}.json')
    if not os.path.isfile(path):
        raise FileNotFoundError(f'{path} does not exist: generate the off-road world with `python '
                                f'tools/create_data.py synthetic --world offroad --stereo --out {root}`')
    with open(path) as f:
        return json.load(f)


def load_records(data_root: str, version: str, split: str, camera: str = LEFT) -> List[Dict[str, Any]]:
    """One record per key frame of ``split`` (scene, then time order) with ``camera`` data."""
    scenes = {s['token']: s for s in _table(data_root, version, 'scene')}
    wanted = set(split_scenes(data_root, version, split))
    sensors = {s['token']: s['channel'] for s in _table(data_root, version, 'sensor')}
    calib = {c['token']: c for c in _table(data_root, version, 'calibrated_sensor')}
    samples = {s['token']: s for s in _table(data_root, version, 'sample')}
    by_sample: Dict[str, Dict[str, dict]] = {}
    for sd in _table(data_root, version, 'sample_data'):
        if sd['is_key_frame']:
            ch = sensors[calib[sd['calibrated_sensor_token']]['sensor_token']]
            by_sample.setdefault(sd['sample_token'], {})[ch] = sd
    records = []
    for tok, chans in by_sample.items():
        scene = scenes[samples[tok]['scene_token']]
        if scene['name'] not in wanted or camera not in chans:
            continue
        sd = chans[camera]
        cal = calib[sd['calibrated_sensor_token']]
        rec = dict(token=tok, scene_name=scene['name'], timestamp=samples[tok]['timestamp'],
                   subset=scene['description'].split(' ')[0], img_path=sd['filename'],
                   label_path=aux_name(sd['filename'], 'label'), depth_path=aux_name(sd['filename'], 'depth'),
                   intrinsic=np.asarray(cal['camera_intrinsic'], np.float64), width=sd['width'],
                   height=sd['height'], right_path=None, baseline=None)
        if RIGHT in chans and camera == LEFT:
            rcal = calib[chans[RIGHT]['calibrated_sensor_token']]
            rec['right_path'] = chans[RIGHT]['filename']
            rec['baseline'] = float(np.linalg.norm(np.subtract(rcal['translation'], cal['translation'])))
        records.append(rec)
    records.sort(key=lambda r: (r['scene_name'], r['timestamp']))
    if not records:
        raise DataError(f'split {split!r} of {data_root}/{version} has no key frame with {camera}; '
                        f'its scenes are {sorted(s["name"] for s in scenes.values())[:12]}')
    return records


def label_counts(data_root: str, version: str = 'v1.0-mini', split: str = 'mini_train',
                 num_classes: int = 3, ignore_index: int = 255) -> List[int]:
    """Pixels per class over the split's label PNGs, cached in DATA_ROOT/bevstack_label_counts_*.json."""
    records = load_records(data_root, version, split)
    cache = os.path.join(data_root, f'bevstack_label_counts_{version}_{split}.json')
    if os.path.isfile(cache):
        with open(cache) as f:
            got = json.load(f)
        if got.get('n_files') == len(records) and len(got['counts']) == num_classes:
            return got['counts']
    counts = np.zeros(num_classes, np.int64)
    for rec in records:
        lab = read_png(os.path.join(data_root, rec['label_path']), rec['token'])
        lab = lab[lab != ignore_index]
        counts += np.bincount(lab.ravel(), minlength=num_classes)[:num_classes]
    with open(cache, 'w') as f:
        json.dump(dict(n_files=len(records), counts=counts.tolist()), f)
    return counts.tolist()


def seg_collate(samples: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    """Stack img (B, 3, H, W), gt_seg (B, H, W), depth (B, H, W), intrinsic (B, 3, 3); metas list."""
    batch: Dict[str, Any] = {}
    for key in STACKED:
        if key in samples[0]:
            shapes = {tuple(s[key].shape) for s in samples}
            if len(shapes) != 1:
                raise ValueError(f"seg_collate: '{key}' shapes differ across the batch: {sorted(shapes)}; "
                                 'resize to one size in the pipeline (SegResize)')
            batch[key] = torch.stack([s[key] for s in samples])
    batch['metas'] = [s['meta'] for s in samples]
    return batch


@DATASETS.register_module()
class OffroadSegDataset(Dataset):
    """Left-camera key frames of ``split`` through ``pipeline`` (datasets/transforms/drivable.py)."""

    collate_fn = staticmethod(seg_collate)

    def __init__(self, data_root: str, version: str = 'v1.0-mini', split: str = 'mini_train',
                 pipeline: Sequence[Any] = (), classes: Sequence[str] = DRIVABLE_CLASSES,
                 test_mode: bool = False, subsets: Sequence[str] = ()):
        self.data_root, self.version, self.split = str(data_root), version, split
        self.classes, self.test_mode = tuple(classes), test_mode
        self.infos = load_records(self.data_root, version, split)
        if subsets:
            self.infos = [r for r in self.infos if r['subset'] in subsets]
        self.pipeline = Compose(pipeline)

    def __len__(self) -> int:
        return len(self.infos)

    def __getitem__(self, idx: int) -> Dict[str, Any]:
        rec = self.infos[idx]
        return self.pipeline(dict(rec, intrinsic=rec['intrinsic'].copy(), data_root=self.data_root,
                                  sample_idx=idx, test_mode=self.test_mode))

    def __repr__(self) -> str:
        return (f'OffroadSegDataset(data_root={self.data_root!r}, version={self.version!r}, '
                f'split={self.split!r}, samples={len(self)})')
