"""RobotBEVDataset: key frames of a robot-world split (train / val / test of synthetic_world.json,
or any splits.json) with every camera of the rig (the info cache keeps the nuScenes six only),
each record telling whether its environment had train trajectories (``in_train``: the seed's
Table II rows)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np
from torch.utils.data import Dataset

from bevstack.geometry import camera_ego2img, invert_transform, make_transform
from bevstack.registry import DATASETS

from .bev_labels.backproject import ClassMap
from .bev_labels.params import read_label_params
from .errors import DataError
from .nuscenes_dataset import split_scenes
from .transforms import Compose


def robot_split(data_root: str, version: str, split: str) -> List[str]:
    """Scene names of `split` from ``<data_root>/<version>/splits.json`` (the robot world's train /
    val / test, which shadow the devkit's names), else the devkit's lists."""
    path = Path(data_root) / version / 'splits.json'
    custom = json.loads(path.read_text()) if path.is_file() else {}
    return list(custom[split]) if split in custom else split_scenes(data_root, version, split)


def _environments(root: Path) -> Dict[str, str]:
    meta_path = root / 'synthetic_world.json'
    if meta_path.is_file():
        return json.loads(meta_path.read_text()).get('scene_environment', {})
    return {}


def robot_records(nusc, root: Path, scenes: Sequence[str], train_scenes: Sequence[str]) -> List[dict]:
    """One record per key frame of `scenes` (scene then time order)."""
    env_of = _environments(root)
    train_envs = {env_of.get(s, s) for s in train_scenes}
    records = []
    for scene in nusc.scene:
        if scene['name'] not in scenes:
            continue
        env = env_of.get(scene['name'], nusc.get('log', scene['log_token'])['location'])
        tok, idx = scene['first_sample_token'], 0
        while tok:
            sample = nusc.get('sample', tok)
            records.append(_record(nusc, sample, scene, env, env in train_envs, idx))
            tok, idx = sample['next'], idx + 1
    return records


def _record(nusc, sample, scene, env, in_train, idx) -> dict:
    cams, ego2global, lidar = {}, None, None
    for ch in sorted(sample['data']):
        sd = nusc.get('sample_data', sample['data'][ch])
        if sd['sensor_modality'] == 'lidar':
            lidar = sd
        if sd['sensor_modality'] != 'camera':
            continue
        cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
        pose = nusc.get('ego_pose', sd['ego_pose_token'])
        cam_ego2global = make_transform(pose['translation'], pose['rotation'])
        ego2global = cam_ego2global if ego2global is None or ch == 'CAM_FRONT' else ego2global
        cams[ch] = dict(data_path=sd['filename'], width=int(sd['width']), height=int(sd['height']),
                        intrinsic=np.asarray(cs['camera_intrinsic'], np.float64),
                        cam2ego=make_transform(cs['translation'], cs['rotation']), cam_ego2global=cam_ego2global)
    for cam in cams.values():
        cam['ego2img'] = camera_ego2img(cam['intrinsic'], cam['cam2ego']) @ invert_transform(cam['cam_ego2global']) @ ego2global
    return dict(token=sample['token'], scene_token=scene['token'], scene_name=scene['name'], environment=env,
                in_train=bool(in_train), timestamp=sample['timestamp'], frame_idx=idx, ego2global=ego2global, cams=cams,
                **_lidar_record(nusc, lidar, ego2global))


def _lidar_record(nusc, sd, ego2global) -> dict:
    """``lidar_path`` and ``lidar2ego`` (LiDAR -> the frame's ego, through the LiDAR's own pose); None without one."""
    if sd is None:
        return dict(lidar_path=None, lidar2ego=None)
    cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
    pose = nusc.get('ego_pose', sd['ego_pose_token'])
    to_global = make_transform(pose['translation'], pose['rotation']) @ make_transform(cs['translation'], cs['rotation'])
    return dict(lidar_path=sd['filename'], lidar2ego=invert_transform(ego2global) @ to_global)


def label_classes(label_dir: Path, class_map: Path) -> tuple:
    """The cluster names the labels were made with (``label_dir/params.json``, written by
    tools/create_bev_labels.py, which may have read another --class-map), else the world's class map's."""
    clusters = read_label_params(label_dir).get('clusters')
    if clusters:
        return tuple(clusters)
    return tuple(ClassMap.load(class_map).clusters) if class_map.is_file() else ()


@DATASETS.register_module()
class RobotBEVDataset(Dataset):
    """``split`` of ``<data_root>/<version>/splits.json`` (the robot world writes train / val / test)
    through ``pipeline``; ``train_split`` names the split whose environments count as *in train*;
    ``label_dir`` is the labels' folder: its params.json names the classes (CLASSES, for the legends)."""

    def __init__(self, data_root: str, version: str = 'v1.0-mini', split: str = 'train', pipeline: Sequence[Any] = (),
                 train_split: str = 'train', test_mode: bool = False, label_dir: str = 'bev_labels'):
        from nuscenes.nuscenes import NuScenes
        self.data_root, self.version, self.split, self.test_mode = str(data_root), version, split, test_mode
        root = Path(self.data_root)
        scenes = set(robot_split(self.data_root, version, split))
        train = robot_split(self.data_root, version, train_split)
        nusc = NuScenes(version, self.data_root, verbose=False)
        self.infos = robot_records(nusc, root, scenes, train)
        if not self.infos:
            raise DataError(f'RobotBEVDataset: split {split!r} selects no key frame of {root}/{version}')
        self.label_dir = label_dir
        self.CLASSES = label_classes(root / label_dir, root / 'class_map.json')
        self.pipeline = Compose(pipeline)

    def median_elevation(self, split: str = 'train', label_dir: str | None = None) -> np.ndarray:
        """(H, W) per-cell median max ground over ``split``'s labels (cached; ``label_dir`` defaults to
        the dataset's): the MAE baseline."""
        from .bev_labels.median import cached_median_elevation
        tokens = [r['token'] for r in RobotBEVDataset(self.data_root, self.version, split).infos]
        return cached_median_elevation(str(Path(self.data_root) / (label_dir or self.label_dir)), tokens, split)

    def __len__(self) -> int:
        return len(self.infos)

    def get_results(self, idx: int) -> Dict[str, Any]:
        rec = self.infos[idx]
        names = list(rec['cams'])
        lidar2ego = None if rec['lidar2ego'] is None else rec['lidar2ego'].copy()
        return dict(rec, sample_idx=idx, data_root=self.data_root, cam_names=names, test_mode=self.test_mode,
                    location=rec['environment'], ego2global=rec['ego2global'].copy(), bev_aug=np.eye(4), lidar2ego=lidar2ego,
                    ego2img=np.stack([rec['cams'][c]['ego2img'] for c in names]))

    def __getitem__(self, idx: int) -> Dict[str, Any]:
        return self.pipeline(self.get_results(idx))

    def __repr__(self) -> str:
        return f'RobotBEVDataset(data_root={self.data_root!r}, split={self.split!r}, samples={len(self)})'
