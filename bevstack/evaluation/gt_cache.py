"""Detection ground truth of one split, read from the dataroot's JSON tables and cached as .npz.

Same content as the devkit's ``load_gt`` + ``add_center_dist`` (nuscenes/eval/common/loaders.py)
without building a ``NuScenes`` object: boxes in the global frame in table order, velocity as
``NuScenes.box_velocity`` (centered difference, timestamps x 1e-6, NaN past 1.5 s / 3 s),
lidar+radar point counts, attributes, the key frame's LIDAR_TOP ego position and bike racks.
The cache key hashes the version, split, splits.json and each table file's size and mtime, so
a changed table, version or split is never served stale.
"""
from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import json
import os
import os.path as osp
from dataclasses import dataclass
from itertools import repeat
from operator import add, itemgetter
from typing import Dict, List, Optional

import numpy as np

from bevstack.constants import CATEGORY_TO_DETECTION, LIDAR

from . import json_io
from .detection.boxes import ATTR_INDEX, CLASS_INDEX, DetBoxes, RackBoxes
from .detection.filters import filter_mask
from .detection.protocol import DetectionProtocol

CACHE_FORMAT = 1
TABLES = ('scene', 'sample', 'sample_data', 'ego_pose', 'calibrated_sensor', 'sensor',
          'sample_annotation', 'instance', 'category', 'attribute')
BIKE_RACK = 'static_object.bicycle_rack'
MAX_TIME_DIFF = 1.5  # s, NuScenes.box_velocity default (doubled for a centered difference)


@dataclass
class GroundTruth:
    """GT of one split: unfiltered boxes plus what the filters and validation need."""

    version: str
    split: str
    sample_tokens: List[str]        # the split's samples, in sample-table order
    all_sample_tokens: List[str]    # every sample of the version (to tell unknown from other-split)
    ego_xyz: np.ndarray             # (S, 3) LIDAR_TOP key-frame ego translation per sample
    boxes: DetBoxes                 # sample_idx indexes sample_tokens
    racks: RackBoxes
    predefined_split: bool = True

    def __post_init__(self):
        self.token_index: Dict[str, int] = {t: i for i, t in enumerate(self.sample_tokens)}

    def filtered(self, protocol: DetectionProtocol) -> DetBoxes:
        """GT after the range, zero-point and bike-rack filters."""
        return self.boxes.take(filter_mask(self.boxes, self.ego_xyz, self.racks, protocol))


# ----------------------------------------------------------------------------- splits
@functools.lru_cache(maxsize=1)
def predefined_splits() -> Dict[str, List[str]]:
    """The devkit's split -> scene names (nuscenes/utils/splits.py), read from its source.

    Importing that module imports ``NuScenes`` (matplotlib, scipy, ...: seconds of start-up), so
    its list literals are parsed with ``ast`` instead; ``train`` is train_detect + train_track.
    """
    spec = importlib.util.find_spec('nuscenes')
    if spec is None or not spec.submodule_search_locations:
        raise ImportError('nuscenes-devkit is needed for the predefined split scene lists')
    path = osp.join(list(spec.submodule_search_locations)[0], 'utils', 'splits.py')
    with open(path) as f:
        tree = ast.parse(f.read())
    lists = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.List) and \
                len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            lists[node.targets[0].id] = ast.literal_eval(node.value)
    lists['train'] = sorted(set(lists['train_detect'] + lists['train_track']))
    return {k: lists[k] for k in ('train', 'val', 'test', 'mini_train', 'mini_val',
                                  'train_detect', 'train_track')}


def split_scene_names(dataroot: str, version: str, split: str):
    """(scene names, predefined?) with the devkit's version/split compatibility rules."""
    splits = predefined_splits()
    if split in splits:
        need = {'train': 'trainval', 'val': 'trainval', 'train_detect': 'trainval',
                'train_track': 'trainval', 'mini_train': 'mini', 'mini_val': 'mini',
                'test': 'test'}.get(split)
        if need and not version.endswith(need):
            raise ValueError(f"split '{split}' needs a version ending in '{need}', got '{version}'")
        return list(splits[split]), True
    path = osp.join(dataroot, version, 'splits.json')
    if not osp.isfile(path):
        raise ValueError(f"split '{split}' is not a nuScenes split and {path} does not exist; "
                         f'predefined splits: {sorted(splits)}')
    with open(path) as f:
        custom = json.load(f)
    if split not in custom or not isinstance(custom[split], list):
        raise ValueError(f"split '{split}' is not a list of scene names in {path} "
                         f'(found: {sorted(custom)})')
    return list(custom[split]), False


# ----------------------------------------------------------------------------- cache key
def cache_key(dataroot: str, version: str, split: str) -> str:
    """Hash of what the GT depends on: format, version, split, splits.json and the tables' stats."""
    h = hashlib.sha1(f'{CACHE_FORMAT}|{version}|{split}'.encode())
    table_dir = osp.join(dataroot, version)
    for name in TABLES + ('splits',):
        path = osp.join(table_dir, f'{name}.json')
        if osp.isfile(path):
            st = os.stat(path)
            h.update(f'|{name}:{st.st_size}:{st.st_mtime_ns}'.encode())
        elif name != 'splits':
            raise FileNotFoundError(f'nuScenes table {path} is missing (dataroot={dataroot!r}, '
                                    f'version={version!r})')
    return h.hexdigest()[:20]


def cache_path(dataroot: str, version: str, split: str, cache_dir: Optional[str] = None) -> str:
    cache_dir = cache_dir or osp.join(dataroot, '.bevstack_cache')
    return osp.join(cache_dir, f'gt_{version}_{split}_{cache_key(dataroot, version, split)}.npz')


# ----------------------------------------------------------------------------- table loader
def _load_table(dataroot: str, version: str, name: str) -> list:
    return json_io.load_json(osp.join(dataroot, version, f'{name}.json'))


def build_ground_truth(dataroot: str, version: str, split: str) -> GroundTruth:
    """Read the tables and build the split's GT (slow path; see load_ground_truth)."""
    with json_io.gc_paused():  # the tables are millions of acyclic objects
        return _build_ground_truth(dataroot, version, split)


def _velocities(trans: np.ndarray, prev: np.ndarray, nxt: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """(A, 2) NuScenes.box_velocity[:2] for every annotation (prev/next: index or -1)."""
    has_p, has_n = prev >= 0, nxt >= 0
    first = np.where(has_p, prev, np.arange(len(prev)))
    last = np.where(has_n, nxt, np.arange(len(nxt)))
    pos_diff = trans[last] - trans[first]
    time_diff = 1e-6 * ts[last] - 1e-6 * ts[first]
    max_diff = np.where(has_p & has_n, 2 * MAX_TIME_DIFF, MAX_TIME_DIFF)
    with np.errstate(divide='ignore', invalid='ignore'):
        vel = pos_diff / time_diff[:, None]
    vel[(time_diff > max_diff) | ~(has_p | has_n)] = np.nan
    return vel[:, :2]


def _attributes(anns: list, attr_name: Dict[str, str]) -> np.ndarray:
    """(A,) attribute index per annotation (-1: none); more than one attribute is an error."""
    toks = list(map(itemgetter('attribute_tokens'), anns))
    counts = np.fromiter(map(len, toks), np.int64, len(toks))
    if (counts > 1).any():
        a = anns[int(np.argmax(counts > 1))]
        raise ValueError(f"sample_annotation {a['token']} has {len(a['attribute_tokens'])} "
                         'attributes; detection GT allows at most one')
    out = np.full(len(anns), -1, dtype=np.int64)
    one = np.flatnonzero(counts == 1)
    names = map(attr_name.__getitem__, map(itemgetter(0), map(toks.__getitem__, one.tolist())))
    out[one] = np.fromiter(map(ATTR_INDEX.get, names, repeat(-1)), np.int64, len(one))
    return out


def _build_ground_truth(dataroot: str, version: str, split: str) -> GroundTruth:
    scene_names, predefined = split_scene_names(dataroot, version, split)
    scenes = _load_table(dataroot, version, 'scene')
    wanted = set(scene_names)
    split_scenes = {s['token'] for s in scenes if s['name'] in wanted}
    samples = _load_table(dataroot, version, 'sample')
    all_tokens = [s['token'] for s in samples]
    ts_of = {s['token']: s['timestamp'] for s in samples}
    tokens = [s['token'] for s in samples if s['scene_token'] in split_scenes]
    if not tokens:
        raise ValueError(f"split '{split}' has no samples in {dataroot}/{version} "
                         f'({len(scene_names)} scene names, none found in scene.json)')
    index = {t: i for i, t in enumerate(tokens)}

    # LIDAR_TOP key-frame sample_data -> ego pose (last key frame wins, as NuScenes' index).
    sensor_channel = {s['token']: s['channel'] for s in _load_table(dataroot, version, 'sensor')}
    cs_channel = {c['token']: sensor_channel[c['sensor_token']]
                  for c in _load_table(dataroot, version, 'calibrated_sensor')}
    sds = _load_table(dataroot, version, 'sample_data')
    sd_tokens = list(map(itemgetter('sample_token'), sds))
    keep = np.flatnonzero(
        np.fromiter(map(itemgetter('is_key_frame'), sds), bool, len(sds)) &
        np.fromiter(map(index.__contains__, sd_tokens), bool, len(sds)) &
        np.fromiter(map(LIDAR.__eq__, map(cs_channel.__getitem__, map(
            itemgetter('calibrated_sensor_token'), sds))), bool, len(sds))).tolist()
    pose_of = dict(zip(map(sd_tokens.__getitem__, keep),
                       map(itemgetter('ego_pose_token'), map(sds.__getitem__, keep))))
    missing = [t for t in tokens if t not in pose_of]
    if missing:
        raise ValueError(f'sample {missing[0]} (and {len(missing) - 1} more) has no key-frame '
                         f'{LIDAR} sample_data in {dataroot}/{version}; its ego pose places the boxes')
    need = set(pose_of.values())
    poses = {p['token']: p['translation'] for p in _load_table(dataroot, version, 'ego_pose')
             if p['token'] in need}
    ego_xyz = np.array([poses[pose_of[t]] for t in tokens], dtype=np.float64).reshape(-1, 3)

    cat_name = {c['token']: c['name'] for c in _load_table(dataroot, version, 'category')}
    inst_cat = {i['token']: cat_name[i['category_token']]
                for i in _load_table(dataroot, version, 'instance')}
    attr_name = {a['token']: a['name'] for a in _load_table(dataroot, version, 'attribute')}
    anns = _load_table(dataroot, version, 'sample_annotation')
    n = len(anns)
    col = (lambda key: list(map(itemgetter(key), anns)))  # C-level passes over the records
    ann_pos = dict(zip(col('token'), range(n)))
    trans = np.array(col('translation'), dtype=np.float64).reshape(-1, 3)
    prev = np.fromiter(map(ann_pos.get, col('prev'), repeat(-1)), np.int64, n)
    nxt = np.fromiter(map(ann_pos.get, col('next'), repeat(-1)), np.int64, n)
    ann_tokens = col('sample_token')
    ts = np.fromiter(map(ts_of.__getitem__, ann_tokens), np.float64, n)
    cats = list(map(inst_cat.__getitem__, col('instance_token')))
    ann_sample = np.fromiter(map(index.get, ann_tokens, repeat(-1)), np.int64, n)
    det = np.fromiter(map(CLASS_INDEX.get, map(CATEGORY_TO_DETECTION.get, cats), repeat(-1)), np.int64, n)
    in_split = ann_sample >= 0
    sel = np.flatnonzero(in_split & (det >= 0))
    sel = sel[np.argsort(ann_sample[sel], kind='stable')]  # by sample, table order inside (sample['anns'])
    vel = _velocities(trans, prev, nxt, ts)[sel]
    sel_anns = list(map(anns.__getitem__, sel.tolist()))
    boxes = DetBoxes.from_quaternions(
        ann_sample[sel], det[sel], trans[sel], list(map(itemgetter('size'), sel_anns)),
        list(map(itemgetter('rotation'), sel_anns)), vel, _attributes(sel_anns, attr_name), None,
        np.fromiter(map(add, map(itemgetter('num_lidar_pts'), sel_anns),
                        map(itemgetter('num_radar_pts'), sel_anns)), np.int64, len(sel_anns)))
    rk = np.flatnonzero(in_split & np.fromiter(map(BIKE_RACK.__eq__, cats), bool, n))
    rk_anns = list(map(anns.__getitem__, rk.tolist()))
    racks = RackBoxes(ann_sample[rk], trans[rk].reshape(-1, 3),
                      np.array(list(map(itemgetter('size'), rk_anns)), dtype=np.float64).reshape(-1, 3),
                      np.array(list(map(itemgetter('rotation'), rk_anns)), dtype=np.float64).reshape(-1, 4))
    return GroundTruth(version, split, tokens, all_tokens, ego_xyz, boxes, racks, predefined)


# ----------------------------------------------------------------------------- npz cache
_BOX_FIELDS = ('sample_idx', 'labels', 'translation', 'size', 'yaw', 'velocity', 'attrs', 'num_pts')
_RACK_FIELDS = ('sample_idx', 'translation', 'size', 'rotation')


def save_ground_truth(gt: GroundTruth, path: str) -> None:
    os.makedirs(osp.dirname(path) or '.', exist_ok=True)
    arrays = {f'box_{k}': getattr(gt.boxes, k) for k in _BOX_FIELDS}
    arrays.update({f'rack_{k}': getattr(gt.racks, k) for k in _RACK_FIELDS})
    arrays.update(ego_xyz=gt.ego_xyz, sample_tokens=np.array(gt.sample_tokens),
                  all_sample_tokens=np.array(gt.all_sample_tokens))
    meta = json.dumps({'format': CACHE_FORMAT, 'version': gt.version, 'split': gt.split,
                       'predefined_split': gt.predefined_split})
    tmp = f'{path}.tmp{os.getpid()}.npz'
    np.savez(tmp, meta=np.array(meta), **arrays)
    os.replace(tmp, path)


def read_ground_truth(path: str) -> GroundTruth:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z['meta']))
        if meta.get('format') != CACHE_FORMAT:
            raise ValueError(f'{path}: GT cache format {meta.get("format")} != {CACHE_FORMAT}')
        boxes = DetBoxes(**{k: z[f'box_{k}'] for k in _BOX_FIELDS})
        racks = RackBoxes(*(z[f'rack_{k}'] for k in _RACK_FIELDS))
        return GroundTruth(meta['version'], meta['split'], z['sample_tokens'].tolist(),
                           z['all_sample_tokens'].tolist(), z['ego_xyz'], boxes, racks,
                           meta['predefined_split'])


def load_ground_truth(dataroot: str, version: str, split: str, cache_dir: Optional[str] = None,
                      use_cache: bool = True) -> GroundTruth:
    """The split's GT from the cache, building (and caching) it from the tables on a miss."""
    path = cache_path(dataroot, version, split, cache_dir)
    if use_cache and osp.isfile(path):
        return read_ground_truth(path)
    gt = build_ground_truth(dataroot, version, split)
    if use_cache:
        save_ground_truth(gt, path)
    return gt
