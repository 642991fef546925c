"""NuScenesDataset: key frames of one split from the info cache, through a transform pipeline."""
from __future__ import annotations

import json
import os
import warnings
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from torch.utils.data import Dataset

from bevstack.constants import CAMERAS, DETECTION_CLASSES
from bevstack.errors import ConfigValueError
from bevstack.registry import DATASETS

from .errors import DataError, SampleLoadError
from .info_cache import (check_tables, create_info_cache, default_info_path,
                         load_info_cache)
from .transforms import Compose
from .transforms.filters import check_classes

PREDEFINED_SPLITS = {'mini_train': 'mini', 'mini_val': 'mini', 'train': 'trainval',
                     'val': 'trainval', 'test': 'test'}


def split_scenes(data_root: str, version: str, split: str) -> List[str]:
    """Scene names of ``split``: the devkit's lists, or ``<data_root>/<version>/splits.json``."""
    if split in PREDEFINED_SPLITS:
        suffix = PREDEFINED_SPLITS[split]
        if not version.endswith(suffix):
            raise DataError(f"split {split!r} needs a version ending in '{suffix}', got "
                            f'{version!r} (mini_* -> v1.0-mini, train/val -> v1.0-trainval)')
        from nuscenes.utils.splits import create_splits_scenes
        return list(create_splits_scenes()[split])
    custom = os.path.join(data_root, version, 'splits.json')
    custom_splits = {}
    if os.path.isfile(custom):
        with open(custom) as f:
            try:
                custom_splits = json.load(f)
            except ValueError as err:
                raise DataError(f'{custom} is not valid JSON ({err}); fix it or delete it to use the '
                                f'predefined splits') from err
    if split not in custom_splits:
        raise DataError(f'unknown split {split!r}; valid: {sorted(PREDEFINED_SPLITS)} or a key '
                        f'of {custom} ({sorted(custom_splits) or "file absent"})')
    return list(custom_splits[split])


@DATASETS.register_module()
class NuScenesDataset(Dataset):
    """Key frames of ``split`` of a nuScenes-format root (real or synthetic), ordered by scene
    then time; ``__getitem__`` runs ``pipeline`` and returns a contract sample.

    ``info_path=None`` uses ``<data_root>/bevstack_infos_<version>.npz``, building (or, when
    its tables changed, rebuilding) it with a message.  With ``skip_bad_samples`` a sample that
    fails to load (:class:`SampleLoadError`) is counted in ``skipped`` and the next one served.
    """

    def __init__(self, data_root: str, version: str = 'v1.0-mini', split: str = 'mini_train',
                 info_path: Optional[str] = None, pipeline: Sequence[Any] = (),
                 classes: Sequence[str] = DETECTION_CLASSES, test_mode: bool = False,
                 skip_bad_samples: bool = False):
        self.data_root, self.version, self.split = str(data_root), version, split
        self.classes = check_classes(classes, 'NuScenesDataset')
        self.test_mode, self.skip_bad_samples = test_mode, skip_bad_samples
        if test_mode and skip_bad_samples:
            raise ConfigValueError('NuScenesDataset: skip_bad_samples=True is refused in test_mode '
                             '(a skipped sample would silently change the metrics)')
        check_tables(self.data_root, version)
        scenes = set(split_scenes(self.data_root, version, split))
        all_infos, self.cache_header = self._load_infos(info_path)
        self.infos = [r for r in all_infos if r['scene_name'] in scenes]
        if not self.infos:
            have = sorted({r['scene_name'] for r in all_infos})
            raise DataError(f'split {split!r} selects no key frame of {self.data_root}/{version}: '
                            f'its scenes are {have[:12]}{"..." if len(have) > 12 else ""}, the '
                            f'split wants {sorted(scenes)[:12]}')
        self.pipeline = Compose(pipeline)
        self.skipped: Dict[str, str] = {}

    def _load_infos(self, info_path: Optional[str]) -> Tuple[List[dict], dict]:
        if info_path is not None:  # the user's file: refuse a mismatch, never overwrite it
            return load_info_cache(info_path, self.data_root, self.version)
        path = default_info_path(self.data_root, self.version)
        if os.path.isfile(path):
            try:
                return load_info_cache(path, self.data_root, self.version)
            except DataError as err:  # stale, other root/version, old format or unreadable
                print(f'NuScenesDataset: {err}. Rebuilding it.')
        else:
            print(f'NuScenesDataset: no info cache at {path}; building it (once).')
        try:
            create_info_cache(self.data_root, self.version)
        except PermissionError as err:
            raise DataError(f'cannot write the info cache into {self.data_root} ({err}); run '
                            f'`python tools/create_data.py nuscenes --dataroot {self.data_root} '
                            f'--version {self.version} --out DIR` and pass info_path='
                            f'DIR/bevstack_infos_{self.version}.npz') from err
        return load_info_cache(path, self.data_root, self.version)

    def __len__(self) -> int:
        return len(self.infos)

    def get_scene_order(self) -> List[Tuple[str, List[int]]]:
        """[(scene_token, [dataset indices in time order]), ...] in dataset order."""
        order: Dict[str, List[int]] = {}
        for i, rec in enumerate(self.infos):
            order.setdefault(rec['scene_token'], []).append(i)
        return list(order.items())

    def get_results(self, idx: int) -> Dict[str, Any]:
        """The pipeline's input: a copy of record ``idx`` with contract-named target keys."""
        rec = self.infos[idx]
        cam_names = [c for c in CAMERAS if c in rec['cams']]
        results = {k: rec[k] for k in ('token', 'scene_token', 'scene_name', 'timestamp',
                                       'frame_idx', 'location', 'lidar_path', 'cams')}
        results.update(
            sample_idx=idx, data_root=self.data_root, classes=self.classes,
            test_mode=self.test_mode, ego2global=rec['ego2global'].copy(), cam_names=cam_names,
            lidar2ego=rec['lidar2ego'].copy(),
            ego2img=np.stack([rec['cams'][c]['ego2img'] for c in cam_names]) if cam_names
            else np.zeros((0, 4, 4)), bev_aug=np.eye(4),
            gt_traj=rec['gt_fut_traj'].copy(), gt_traj_mask=rec['gt_fut_mask'].copy(),
            gt_past=rec['gt_past_traj'].copy(), gt_past_mask=rec['gt_past_mask'].copy())
        for key in ('gt_boxes', 'gt_labels', 'gt_attrs', 'gt_names', 'instance_tokens',
                    'num_lidar_pts', 'num_radar_pts', 'valid_flag', 'velocity_valid'):
            results[key] = rec[key].copy()
        return results

    def __getitem__(self, idx: int) -> Dict[str, Any]:
        if not self.skip_bad_samples:
            return self.pipeline(self.get_results(idx))
        for step in range(len(self)):
            i = (idx + step) % len(self)
            try:
                return self.pipeline(self.get_results(i))
            except SampleLoadError as err:
                self.skipped[self.infos[i]['token']] = str(err)
                warnings.warn(f'NuScenesDataset: skipped sample {self.infos[i]["token"]} '
                              f'({len(self.skipped)} skipped so far in this process): {err}')
        raise DataError(f'NuScenesDataset: every sample of split {self.split!r} failed to load; '
                        f'first error: {next(iter(self.skipped.values()))}')

    def __repr__(self) -> str:
        return (f'NuScenesDataset(data_root={self.data_root!r}, version={self.version!r}, '
                f'split={self.split!r}, samples={len(self)}, skipped={len(self.skipped)})')
