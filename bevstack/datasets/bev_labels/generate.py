"""BEV labels per key frame from depth + semantic images + poses (seed 000 Sec. III-A), per
trajectory: back-project every valid depth pixel to the global frame with its cluster label,
voxel-downsample, then per key frame crop around the ego, compute the ground layers per cell and
mode-filter the semantics.  Writes DATAROOT/bev_labels/<sample_token>.npz (+ preview/<token>.png)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from bevstack.geometry import make_transform

from ..errors import DataError
from .backproject import ClassMap, backproject, read_image
from .columns import IGNORE, ground_layers, mode_filter, unobserved_ground
from .config import LabelConfig
from .params import write_label_params
from .voxels import VoxelAccumulator

CLUSTER_COLOURS = np.array([[128, 128, 128], [200, 170, 90], [80, 170, 60], [40, 40, 200], [220, 40, 200]], np.uint8)
LABEL_DIR = 'bev_labels'


def _aux(fname: str, kind: str) -> str:
    parts = Path(fname).parts
    return str(Path(kind, *parts[1:-1], Path(parts[-1]).stem + '.png'))


def camera_views(nusc, sample: dict) -> list:
    """Per camera of a sample: channel, files, intrinsic, cam2global, ego2global, camera height."""
    views = []
    for ch, sd_tok in sorted(sample['data'].items()):
        sd = nusc.get('sample_data', sd_tok)
        if sd['sensor_modality'] != 'camera':
            continue
        cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
        pose = nusc.get('ego_pose', sd['ego_pose_token'])
        ego2global = make_transform(pose['translation'], pose['rotation'])
        cam2ego = make_transform(cs['translation'], cs['rotation'])
        views.append({'channel': ch, 'file': sd['filename'], 'shape': (sd['height'], sd['width']),
                      'intrinsic': np.asarray(cs['camera_intrinsic'], np.float64), 'ego2global': ego2global,
                      'cam2global': ego2global @ cam2ego, 'height': float(cs['translation'][2])})
    return views


def _rgb_shape(root: Path, view: dict, token: str) -> tuple:
    if view['shape'][0] > 0:
        return view['shape']
    img = cv2.imread(str(root / view['file']))
    if img is None:
        raise DataError(f'sample {token}: RGB image {root / view["file"]} is missing or unreadable')
    return img.shape[:2]


def frame_points(root: Path, views: list, token: str, cmap: ClassMap, unmapped: str, stats: dict):
    """Global points (P, 3) and labels (P,) (cluster index, len(clusters) = ignored) of one key frame."""
    pts, labs = [], []
    n_cls = len(cmap.clusters)
    for view in views:
        shape = _rgb_shape(root, view, token)
        dpath, spath = root / _aux(view['file'], 'depth'), root / _aux(view['file'], 'semantic')
        depth = read_image(dpath, 'depth', token, shape)
        if depth.dtype != np.uint16:
            raise DataError(f'sample {token}: depth image {dpath} is {depth.dtype}; expected uint16 millimetres')
        depth = depth.astype(np.float32) / 1000.0
        raw = read_image(spath, 'semantic', token, shape)
        p, valid = backproject(depth, view['intrinsic'], view['cam2global'])
        unknown = ~cmap.known[raw]  # every pixel, with or without depth
        if unknown.any() and unmapped == 'error':
            raise DataError(f'sample {token}: semantic image {spath} has raw ids {sorted(set(raw[unknown].tolist()))} '
                            f'absent from {cmap.source}; add them to the class map or pass --unmapped ignore')
        lab = np.where(unknown[valid], n_cls, cmap.lut[raw[valid]])
        lab = np.where(lab == IGNORE, n_cls, lab)
        stats['pixels'] += depth.size
        stats['invalid_depth'] += int(depth.size - valid.sum())
        stats['unmapped'] += int(unknown.sum())
        pts.append(p)
        labs.append(lab.astype(np.uint8))
    return np.concatenate(pts), np.concatenate(labs)


def frame_labels(points: np.ndarray, labels: np.ndarray, ego2global: np.ndarray, ref_height: float,
                 cfg: LabelConfig, n_classes: int) -> dict:
    """The label layers (size, size) of one key frame from the trajectory's voxel cloud; rows
    along +x from -range/2, columns along +y (bevstack's BEV raster convention); elevations are
    relative to the camera height."""
    local = (points - ego2global[:3, 3]) @ ego2global[:3, :3]
    local[:, 2] -= ref_height
    n = cfg.size
    rc = np.floor((local[:, :2] + cfg.range / 2) / cfg.res).astype(np.int64)
    keep = (rc >= 0).all(1) & (rc < n).all(1) & (np.abs(local[:, 2]) <= cfg.z_range)
    lab = labels[keep]
    lab = np.where(lab >= n_classes, IGNORE, lab).astype(np.uint8)
    cells = ground_layers(rc[keep, 0] * n + rc[keep, 1], local[keep, 2], lab, n * n, cfg.gap, cfg.min_points)
    sem = mode_filter(cells['semantic'].reshape(n, n), cfg.smooth, n_classes)
    return {'semantic': sem, 'elev_max_ground': cells['max_ground'].reshape(n, n),
            'elev_min_ground': cells['min_ground'].reshape(n, n), 'ceiling': cells['ceiling'].reshape(n, n),
            'count': np.minimum(cells['count'], 65535).astype(np.uint16).reshape(n, n)}


def write_preview(path: Path, layers: dict, z_range: float, unobserved: np.ndarray | None = None) -> None:
    """Semantic clusters | max-ground elevation, forward up, left on the left (black = invalid; white on
    the elevation: `unobserved` cells, where only an overhang was seen)."""
    sem = layers['semantic'][::-1, ::-1]
    colour = np.where((sem < len(CLUSTER_COLOURS))[..., None], CLUSTER_COLOURS[np.minimum(sem, 4)], 0)
    elev = layers['elev_max_ground'][::-1, ::-1]
    grey = np.clip((np.nan_to_num(elev, nan=-z_range) + z_range) / (2 * z_range) * 255, 0, 255).astype(np.uint8)
    emap = np.where(np.isfinite(elev)[..., None], cv2.applyColorMap(grey, cv2.COLORMAP_VIRIDIS), 0)
    if unobserved is not None:
        emap[unobserved[::-1, ::-1]] = 255
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate([colour[..., ::-1], emap], 1).astype(np.uint8))


def scene_labels(nusc, scene: dict, root: Path, out: Path, cfg: LabelConfig, cmap: ClassMap, stats: dict,
                 previews: bool = True, bar=None) -> None:
    """Labels of every key frame of one trajectory (scene)."""
    samples, tok = [], scene['first_sample_token']
    while tok:
        samples.append(nusc.get('sample', tok))
        tok = samples[-1]['next']
    acc = VoxelAccumulator(cfg.voxel, len(cmap.clusters) + 1)
    frames = []
    for s in samples:
        views = camera_views(nusc, s)
        if not views:
            raise DataError(f'sample {s["token"]}: no camera sample_data; BEV labels need depth + semantic cameras')
        acc.add(*frame_points(root, views, s['token'], cmap, cfg.unmapped, stats))
        ref = next((v for v in views if v['channel'] == 'CAM_FRONT'), views[0])
        frames.append((s['token'], ref['ego2global'], float(np.mean([v['height'] for v in views]))))
    points, labels = acc.result()
    stats['voxels'] += len(points)
    for token, ego2global, height in frames:
        layers = frame_labels(points, labels, ego2global, height, cfg, len(cmap.clusters))
        np.savez_compressed(out / f'{token}.npz', **layers, ref_height=np.float32(height))
        unobserved = unobserved_ground(layers['elev_min_ground'], cfg.gap)
        if previews:
            write_preview(out / 'preview' / f'{token}.png', layers, cfg.z_range, unobserved)
        stats['frames'] += 1
        stats['valid_cells'] += int(np.isfinite(layers['elev_max_ground']).sum())
        stats['unobserved_ground_cells'] += int(unobserved.sum())
        if bar is not None:
            bar.update(1)


def generate_bev_labels(dataroot, version: str, cfg: LabelConfig | None = None, class_map=None, out=None,
                        scenes=None, previews: bool = True, progress: bool = True) -> dict:
    """Write the labels of every key frame (of `scenes` names, default all) under DATAROOT/bev_labels
    (or `out`); returns the counts (frames, pixels, invalid_depth, unmapped, voxels, valid_cells,
    unobserved_ground_cells: valid cells where only an overhang was seen, `columns.unobserved_ground`)."""
    from nuscenes.nuscenes import NuScenes
    cfg = cfg or LabelConfig()
    root = Path(dataroot)
    cmap = ClassMap.load(class_map or root / 'class_map.json')
    nusc = NuScenes(version, str(root), verbose=False)
    chosen = [sc for sc in nusc.scene if scenes is None or sc['name'] in set(scenes)]
    if scenes is not None and len(chosen) != len(set(scenes)):
        missing = sorted(set(scenes) - {sc['name'] for sc in chosen})
        raise DataError(f'scenes {missing}: not in {root}/{version}/scene.json')
    out = Path(out) if out is not None else root / LABEL_DIR
    out.mkdir(parents=True, exist_ok=True)
    stats = dict.fromkeys(('frames', 'pixels', 'invalid_depth', 'unmapped', 'voxels', 'valid_cells',
                           'unobserved_ground_cells'), 0)
    total = sum(sc['nbr_samples'] for sc in chosen)
    with tqdm(total=total, desc='bev labels', disable=not progress) as bar:
        for sc in chosen:
            bar.set_postfix_str(sc['name'])
            scene_labels(nusc, sc, root, out, cfg, cmap, stats, previews, bar)
    write_label_params(out, cfg.to_dict(), cmap.clusters, stats)
    return stats
