"""Sensor output of the synthetic world: camera JPEGs, LIDAR_TOP .pcd.bin, depth/semantic PNGs.

Each key frame is one job (7 sensors); jobs run in worker processes that inherit the world
state by fork.  Also fills each annotation's `num_lidar_pts` (LiDAR hits) and visibility
(visible / unoccluded pixels over all cameras).
"""
from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from bevstack.constants import CAMERAS, LIDAR
from bevstack.geometry import make_transform, yaw_to_quat

from ..core.images import aux_name, depth_to_mm
from ..core.rig import LIDAR_YAW_DEG
from ..core.workers import worker_count
from .lidar import cast_lidar
from .render import BUILDING, pixel_rays, render_camera, sky_colors
from .texture import GroundRaster

_STATE = {}


def _ego2global(pose) -> np.ndarray:
    return make_transform([pose[0], pose[1], 0.0], yaw_to_quat(pose[2]))


def _world_boxes(scene_idx: int, t: float):
    """(B, 7) boxes of agents then buildings, and their kinds (class index, BUILDING)."""
    _, tracks, _ = _STATE['sims'][scene_idx]
    town = _STATE['towns_of'][scene_idx]
    boxes = np.concatenate([tracks.boxes_at(t), town.buildings])
    kinds = np.concatenate([tracks.cls, np.full(len(town.buildings), BUILDING)])
    return boxes, kinds


def _render_sample(job):
    scene_idx, k = job
    sc = _STATE['scenes'][scene_idx]
    raster = _STATE['rasters'][sc.location]
    root, size, with_depth = _STATE['root'], _STATE['size'], _STATE['with_depth']
    rng = np.random.default_rng([_STATE['seed'], scene_idx, k, 3])
    n_agents = len(sc.cls)
    t_key = (sc.timestamps[k] - sc.timestamps[0]) * 1e-6
    boxes, kinds = _world_boxes(scene_idx, t_key)
    lidar_cal = sc.calib[LIDAR]
    ego2global = _ego2global(sc.ego_pose[k, 0])
    origin = (ego2global @ np.r_[lidar_cal['translation'], 1.0])[:3]
    points, hits = cast_lidar(raster, origin, sc.ego_pose[k, 0, 2] + np.deg2rad(LIDAR_YAW_DEG), boxes, kinds, rng)
    path = root / sc.files[LIDAR][k]
    path.parent.mkdir(parents=True, exist_ok=True)
    points.tofile(path)
    visible, crossing = np.zeros(len(boxes)), np.zeros(len(boxes))
    sun = _STATE['sun'][scene_idx]
    for c, cam in enumerate(CAMERAS):
        t_cam = (sc.cam_timestamps[k, c] - sc.timestamps[0]) * 1e-6
        cam_boxes, _ = _world_boxes(scene_idx, t_cam)
        cam2global = _ego2global(sc.ego_pose[k, 1 + c]) @ sc.calib[cam]['cam2ego']
        rgb, depth, sem, vis, cross = render_camera(
            raster, cam2global[:3, 3], cam2global[:3, :3], sc.calib[cam]['intrinsic'], size, cam_boxes, kinds,
            sun, rng, rays=_STATE['rays'][(scene_idx, cam)][0], sky=_STATE['rays'][(scene_idx, cam)][1])
        visible += vis
        crossing += cross
        fname = sc.files[cam][k]
        path = root / fname
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 92])
        if with_depth:
            for kind, img in (('depth', depth_to_mm(depth)), ('semantic', sem)):
                out = root / aux_name(fname, kind)
                out.parent.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(out), img)
    frac = np.where(crossing > 0, visible / np.maximum(crossing, 1), 0.0)[:n_agents]
    return scene_idx, k, hits[:n_agents], frac, visible[:n_agents] > 0


def visibility_level(frac: np.ndarray) -> np.ndarray:
    """nuScenes visibility token ('1'..'4' = v0-40, v40-60, v60-80, v80-100) as int."""
    return 1 + np.searchsorted(np.array([0.4, 0.6, 0.8]), frac, side='right')


def render_scenes(root, towns, scene_data, sims, image_size, with_depth, progress, seed=0, workers=None):
    """Render every key frame of every scene; updates num_lidar and visibility in scene_data."""
    rasters = {loc: GroundRaster(town) for loc, town in towns.items()}
    rays = {}
    for s, sc in enumerate(scene_data):
        for cam in CAMERAS:
            cam_rays = pixel_rays(sc.calib[cam]['intrinsic'], *image_size)
            rays[(s, cam)] = (cam_rays, sky_colors(cam_rays, sc.calib[cam]['cam2ego'][:3, :3]))
    sun_rng = np.random.default_rng([seed, 17])
    suns = []
    for _ in scene_data:
        az, el = sun_rng.uniform(-np.pi, np.pi), sun_rng.uniform(0.5, 1.1)
        suns.append(np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]))
    _STATE.update(scenes=scene_data, sims=sims, rasters=rasters, root=Path(root), size=tuple(image_size),
                  with_depth=with_depth, seed=seed, rays=rays, sun=suns,
                  towns_of=[towns[sc.location] for sc in scene_data])
    jobs = [(s, k) for s, sc in enumerate(scene_data) for k in range(len(sc.timestamps))]
    workers = worker_count(len(jobs), workers)
    bar = tqdm(total=len(jobs), desc='render key frames', disable=not progress)
    try:
        if workers == 1:
            results = map(_render_sample, jobs)
            for res in results:
                _store(scene_data, res)
                bar.update()
        else:
            with mp.get_context('fork').Pool(workers) as pool:
                for res in pool.imap_unordered(_render_sample, jobs, chunksize=2):
                    _store(scene_data, res)
                    bar.update()
    finally:
        bar.close()
        _STATE.clear()


def _store(scene_data, res):
    s, k, hits, frac, seen = res
    scene_data[s].num_lidar[k] = hits
    scene_data[s].visibility[k] = visibility_level(frac)
    # objects no sensor sees (behind buildings, fully occluded) are not annotated, as in nuScenes
    scene_data[s].annotated[k] &= (hits > 0) | seen
