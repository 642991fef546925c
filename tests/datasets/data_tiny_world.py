"""A hand-written 2-scene nuScenes-format root with known answers (for info-cache tests).

Scene ``scene-0061`` (mini_train): the ego drives along its heading (yaw 0.3) at 2 m/s; a car
drives along global +x at 2 m/s in all 4 key frames; a pedestrian stands still in frames 1-2
only; an animal (not a detection class) behind the ego in frame 0.  Scene ``scene-0103`` (mini_val): a static
ego and a barrier.  CAM_BACK fires 20 ms late (its own ego pose is 4 cm further on).
"""
import json
import os

import cv2
import numpy as np
from pyquaternion import Quaternion

from bevstack.constants import CAMERAS

T0, DT = 1_600_000_000_000_000, 500_000
EGO_YAW, EGO_SPEED, EGO_START = 0.3, 2.0, np.array([10.0, 20.0, 0.0])
CAR_START, CAR_VEL = np.array([30.0, 22.0, 1.0]), np.array([2.0, 0.0, 0.0])
PED_POS = np.array([12.0, 30.0, 0.9])
CAM_YAWS = dict(zip(CAMERAS, np.deg2rad([0, -55, 55, 180, 110, -110])))
IMG_W, IMG_H = 160, 90


def yaw_q(yaw):
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def ego_position(k, moving=True):
    heading = np.array([np.cos(EGO_YAW), np.sin(EGO_YAW), 0.0])
    return EGO_START + (EGO_SPEED * 0.5 * k * heading if moving else 0.0)


def car_position(k):
    return CAR_START + CAR_VEL * 0.5 * k


def _cam_rotation(yaw):
    base = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=np.float64)
    rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return list(Quaternion(matrix=rz @ base).elements)


def _chain(records):
    for i, r in enumerate(records):
        r['prev'] = records[i - 1]['token'] if i else ''
        r['next'] = records[i + 1]['token'] if i + 1 < len(records) else ''
    return records


def write_tiny_root(root, version='v1.0-mini'):
    """Write the tables, images and lidar stubs under ``root``; returns ``root``."""
    tab = {k: [] for k in ('attribute', 'calibrated_sensor', 'category', 'ego_pose', 'instance',
                           'log', 'map', 'sample', 'sample_annotation', 'sample_data', 'scene',
                           'sensor', 'visibility')}
    tab['visibility'] = [dict(token='4', level='v80-100', description='')]
    for name in ('vehicle.car', 'human.pedestrian.adult', 'movable_object.barrier', 'animal'):
        tab['category'].append(dict(token=f'cat-{name}', name=name, description=''))
    for name in ('vehicle.moving', 'pedestrian.standing'):
        tab['attribute'].append(dict(token=f'attr-{name}', name=name, description=''))
    for ch in CAMERAS + ('LIDAR_TOP',):
        modality = 'lidar' if ch == 'LIDAR_TOP' else 'camera'
        tab['sensor'].append(dict(token=f'sensor-{ch}', channel=ch, modality=modality))
        if ch == 'LIDAR_TOP':
            cs = dict(translation=[0.9, 0.0, 1.8], rotation=yaw_q(-np.pi / 2), camera_intrinsic=[])
        else:
            cs = dict(translation=[1.0, 0.0, 1.5], rotation=_cam_rotation(CAM_YAWS[ch]),
                      camera_intrinsic=[[100.0, 0, IMG_W / 2], [0, 100.0, IMG_H / 2], [0, 0, 1]])
        tab['calibrated_sensor'].append(dict(token=f'cs-{ch}', sensor_token=f'sensor-{ch}', **cs))
    insts = {}
    for s_i, (scene_name, moving) in enumerate((('scene-0061', True), ('scene-0103', False))):
        log_tok = f'log{s_i}'
        tab['log'].append(dict(token=log_tok, logfile=f'log{s_i}', vehicle='v', date_captured='d',
                               location='boston-seaport'))
        samples = _chain([dict(token=f's{s_i}-{k}', timestamp=T0 + s_i * 10**8 + k * DT,
                               scene_token=f'scene{s_i}') for k in range(4)])
        tab['sample'] += samples
        tab['scene'].append(dict(token=f'scene{s_i}', log_token=log_tok, nbr_samples=4,
                                 first_sample_token=samples[0]['token'],
                                 last_sample_token=samples[-1]['token'], name=scene_name,
                                 description=''))
        for ch in CAMERAS + ('LIDAR_TOP',):
            sds = []
            for k, smp in enumerate(samples):
                late = 20_000 if ch == 'CAM_BACK' else 0
                pos = ego_position(k + late / DT, moving)
                pose_tok = f'pose-{smp["token"]}-{ch}'
                tab['ego_pose'].append(dict(token=pose_tok, timestamp=smp['timestamp'] + late,
                                            rotation=yaw_q(EGO_YAW), translation=pos.tolist()))
                ext = 'pcd.bin' if ch == 'LIDAR_TOP' else 'jpg'
                fname = f'samples/{ch}/{smp["token"]}__{ch}.{ext}'
                sds.append(dict(token=f'sd-{smp["token"]}-{ch}', sample_token=smp['token'],
                                ego_pose_token=pose_tok, calibrated_sensor_token=f'cs-{ch}',
                                timestamp=smp['timestamp'] + late, fileformat=ext,
                                is_key_frame=True, height=0 if ext != 'jpg' else IMG_H,
                                width=0 if ext != 'jpg' else IMG_W, filename=fname))
                path = os.path.join(root, fname)
                os.makedirs(os.path.dirname(path), exist_ok=True)
                if ext == 'jpg':
                    cv2.imwrite(path, np.full((IMG_H, IMG_W, 3), 40 * (1 + CAMERAS.index(ch)),
                                              np.uint8))
                else:
                    np.zeros((1, 5), np.float32).tofile(path)
            tab['sample_data'] += _chain(sds)
        objects = ([('car', 'vehicle.car', 'vehicle.moving', range(4), car_position, [2, 4.5, 1.6]),
                    ('ped', 'human.pedestrian.adult', 'pedestrian.standing', range(1, 3),
                     lambda k: PED_POS, [0.6, 0.7, 1.8]),
                    ('animal', 'animal', None, range(1), lambda k: np.array([4.0, 18.0, 0.5]), [0.5, 1, 0.5])]
                   if moving else
                   [('barrier', 'movable_object.barrier', None, range(4),
                     lambda k: np.array([15.0, 18.0, 0.5]), [2.0, 0.3, 1.0])])
        for name, cat, attr, frames, where, size in objects:
            anns = _chain([dict(token=f'ann-{s_i}-{name}-{k}', sample_token=samples[k]['token'],
                                instance_token=f'inst-{s_i}-{name}', visibility_token='4',
                                attribute_tokens=[f'attr-{attr}'] if attr else [],
                                translation=where(k).tolist(), size=size,
                                rotation=yaw_q(0.0), num_lidar_pts=5 if name != 'ped' else 0,
                                num_radar_pts=0) for k in frames])
            tab['sample_annotation'] += anns
            insts[name] = dict(token=f'inst-{s_i}-{name}', category_token=f'cat-{cat}',
                               nbr_annotations=len(anns), first_annotation_token=anns[0]['token'],
                               last_annotation_token=anns[-1]['token'])
    tab['instance'] = list(insts.values())
    tab['map'] = [dict(token='map0', log_tokens=['log0', 'log1'], category='semantic_prior',
                       filename='maps/prior.png')]
    os.makedirs(os.path.join(root, 'maps'), exist_ok=True)
    cv2.imwrite(os.path.join(root, 'maps', 'prior.png'), np.zeros((4, 4), np.uint8))
    os.makedirs(os.path.join(root, version), exist_ok=True)
    for name, rows in tab.items():
        with open(os.path.join(root, version, f'{name}.json'), 'w') as f:
            json.dump(rows, f)
    return root
