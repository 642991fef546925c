"""A minimal nuScenes-format database written by the evaluation tests themselves.

Only the tables NuScenes() and DetectionEval read; it exists to put the protocol's corner cases
(bike racks, zero-point boxes, velocity gaps, non-detection categories, boxes out of range)
into GT on purpose.  The project's full synthetic world is ``synthetic_root`` (fixtures_world).
"""
import json
import os

import numpy as np

from bevstack.constants import ATTRIBUTES, CATEGORY_TO_DETECTION, DEFAULT_ATTRIBUTE, DETECTION_CLASSES
from bevstack.geometry import (boxes_transform, invert_transform, make_transform, quat_to_yaw,
                               yaw_to_quat)

SCENES = ('scene-0103', 'scene-0916')  # the devkit's mini_val scenes
CATEGORIES = sorted(CATEGORY_TO_DETECTION) + ['static_object.bicycle_rack', 'animal']


def write_tiny_world(root, version='v1.0-mini', samples_per_scene=5, agents=30, seed=0,
                     scenes=SCENES):
    """Write the tables under root/version; returns the list of GT box dicts (global frame)."""
    rng = np.random.default_rng(seed)
    t = {k: [] for k in ('category', 'attribute', 'visibility', 'sensor', 'calibrated_sensor',
                         'ego_pose', 'log', 'map', 'scene', 'sample', 'sample_data', 'instance',
                         'sample_annotation')}
    t['category'] = [dict(token=f'cat{i}', name=n, description='') for i, n in enumerate(CATEGORIES)]
    cat_tok = {c['name']: c['token'] for c in t['category']}
    t['attribute'] = [dict(token=f'attr{i}', name=n, description='') for i, n in enumerate(ATTRIBUTES)]
    attr_tok = {a['name']: a['token'] for a in t['attribute']}
    t['visibility'] = [dict(token='4', level='v80-100', description='')]
    t['sensor'] = [dict(token='sensor_lidar', channel='LIDAR_TOP', modality='lidar')]
    t['calibrated_sensor'] = [dict(token='cs_lidar', sensor_token='sensor_lidar',
                                   translation=[0.9, 0.0, 1.8], rotation=[1, 0, 0, 0],
                                   camera_intrinsic=[])]
    t['log'] = [dict(token='log0', logfile='', vehicle='', date_captured='2026-01-01',
                     location='singapore-onenorth')]
    t['map'] = [dict(token='map0', log_tokens=['log0'], category='semantic_prior',
                     filename='maps/map0.png')]
    gt_boxes = []
    for si, name in enumerate(scenes):
        n_s = samples_per_scene
        stoks = [f'{name}_s{k}' for k in range(n_s)]
        ego0 = rng.uniform(-500, 500, 2)
        for k, stok in enumerate(stoks):
            ts = 1_600_000_000_000_000 + si * 10**9 + k * 500_000 + (700_000 if k == 3 else 0)
            ego = np.r_[ego0 + [4.0 * k, 0.5 * k], 0.0]
            t['ego_pose'].append(dict(token=f'ep_{stok}', translation=ego.tolist(),
                                      rotation=yaw_to_quat(0.1 * k).tolist(), timestamp=ts))
            t['sample_data'].append(dict(
                token=f'sd_{stok}', sample_token=stok, ego_pose_token=f'ep_{stok}',
                calibrated_sensor_token='cs_lidar', timestamp=ts, fileformat='pcd',
                is_key_frame=True, height=0, width=0, filename=f'samples/LIDAR_TOP/{stok}.bin',
                prev='', next=''))
            t['sample'].append(dict(token=stok, timestamp=ts, scene_token=f'scn_{name}',
                                    prev=stoks[k - 1] if k else '',
                                    next=stoks[k + 1] if k + 1 < n_s else ''))
        t['scene'].append(dict(token=f'scn_{name}', log_token='log0', nbr_samples=n_s,
                               first_sample_token=stoks[0], last_sample_token=stoks[-1],
                               name=name, description=''))
        racks = []
        for a in range(agents):
            cat = CATEGORIES[rng.integers(len(CATEGORIES))]
            if a < 3:
                cat = 'static_object.bicycle_rack'
            det = CATEGORY_TO_DETECTION.get(cat)
            itok = f'inst_{name}_{a}'
            start = ego0 + rng.uniform(-55, 55, 2)
            fixed_z = None
            if cat == 'static_object.bicycle_rack':
                racks.append(start)
                fixed_z = 1.0
            elif det in ('bicycle', 'motorcycle') and rng.random() < 0.7 and racks:
                start = racks[rng.integers(len(racks))] + rng.uniform(-0.5, 0.5, 2)  # parked in a rack
                fixed_z = 1.0
            vel = rng.normal(0, 4, 2) if fixed_z is None else np.zeros(2)
            size = [2.0, 4.5, 1.6] if cat == 'static_object.bicycle_rack' else rng.uniform(0.4, 5, 3)
            present = [k for k in range(n_s) if rng.random() < 0.85]
            anns = []
            for k in present:
                stok = stoks[k]
                xy = start + vel * 0.5 * k
                attr = DEFAULT_ATTRIBUTE.get(det, '') if det else ''
                if attr and rng.random() < 0.3:
                    attr = ''
                npts = int(rng.integers(0, 3)) if rng.random() < 0.2 else int(rng.integers(3, 90))
                anns.append(dict(
                    token=f'ann_{itok}_{k}', sample_token=stok, instance_token=itok,
                    visibility_token='4', attribute_tokens=[attr_tok[attr]] if attr else [],
                    translation=[float(xy[0]), float(xy[1]), fixed_z or float(rng.uniform(0.5, 1.5))],
                    size=[float(v) for v in size],
                    rotation=yaw_to_quat(np.arctan2(vel[1], vel[0]) + rng.normal(0, .05)).tolist(),
                    prev='', next='', num_lidar_pts=npts, num_radar_pts=0 if npts == 0 else 1))
            for j in range(1, len(anns)):
                anns[j - 1]['next'], anns[j]['prev'] = anns[j]['token'], anns[j - 1]['token']
            if not anns:
                continue
            t['instance'].append(dict(token=itok, category_token=cat_tok[cat],
                                      nbr_annotations=len(anns), first_annotation_token=anns[0]['token'],
                                      last_annotation_token=anns[-1]['token']))
            t['sample_annotation'].extend(anns)
            if det:
                gt_boxes.extend(dict(a, detection_name=det) for a in anns)
    # shuffle the annotation table so per-sample order is not the insertion order
    order = rng.permutation(len(t['sample_annotation']))
    t['sample_annotation'] = [t['sample_annotation'][i] for i in order]
    os.makedirs(os.path.join(root, version), exist_ok=True)
    os.makedirs(os.path.join(root, 'maps'), exist_ok=True)
    open(os.path.join(root, 'maps', 'map0.png'), 'wb').close()
    for name, rows in t.items():
        with open(os.path.join(root, version, f'{name}.json'), 'w') as f:
            json.dump(rows, f)
    return gt_boxes, [s['token'] for s in t['sample']]


def noisy_submission(gt_boxes, sample_tokens, seed=0, fp_per_sample=8, path=None):
    """Predictions near the GT (misses, duplicates, FPs, NaN velocities) as a submission dict."""
    rng = np.random.default_rng(seed)
    results = {s: [] for s in sample_tokens}
    classes = sorted(set(CATEGORY_TO_DETECTION.values()))
    for g in gt_boxes:
        for _ in range(int(rng.random() < 0.85) + int(rng.random() < 0.2)):
            yaw = 2 * np.arctan2(g['rotation'][3], g['rotation'][0]) + rng.normal(0, 0.3)
            vel = rng.normal(0, 2, 2).tolist() if rng.random() > 0.1 else [float('nan')] * 2
            results[g['sample_token']].append(dict(
                sample_token=g['sample_token'],
                translation=(np.array(g['translation']) + rng.normal(0, 0.7, 3)).tolist(),
                size=(np.array(g['size']) * rng.uniform(0.8, 1.2, 3)).tolist(),
                rotation=yaw_to_quat(yaw).tolist(), velocity=vel,
                detection_name=g['detection_name'],
                detection_score=float(np.round(rng.random(), 2)),
                attribute_name=DEFAULT_ATTRIBUTE[g['detection_name']]))
    anchors = {}
    for g in gt_boxes:
        anchors.setdefault(g['sample_token'], g['translation'])
    for s in sample_tokens:
        anchor = anchors.get(s, [0, 0, 0])
        for _ in range(fp_per_sample):
            c = classes[rng.integers(len(classes))]
            results[s].append(dict(
                sample_token=s, translation=(np.array(anchor) + rng.uniform(-40, 40, 3)).tolist(),
                size=rng.uniform(0.5, 4, 3).tolist(), rotation=yaw_to_quat(rng.uniform(-3, 3)).tolist(),
                velocity=[0.0, 0.0], detection_name=c, detection_score=float(rng.random()),
                attribute_name=DEFAULT_ATTRIBUTE[c]))
    sub = {'meta': {'use_camera': True, 'use_lidar': False, 'use_radar': False, 'use_map': False,
                    'use_external': False}, 'results': results}
    if path:
        with open(path, 'w') as f:
            json.dump(sub, f)
    return sub


def ego_batches(root, sub, batch_size=3):
    """Turn a global-frame submission into contract-style (batch, predictions) pairs."""
    with open(os.path.join(root, 'v1.0-mini', 'ego_pose.json')) as f:
        poses = {p['token']: p for p in json.load(f)}
    out, metas, preds = [], [], []
    for tok, boxes in sub['results'].items():
        pose = poses[f'ep_{tok}']
        e2g = make_transform(pose['translation'], pose['rotation'])
        g = np.array([b['translation'] + b['size'] + [quat_to_yaw(np.array(b['rotation']))]
                      + b['velocity'] for b in boxes]).reshape(-1, 9)
        ego = boxes_transform(np.nan_to_num(g), invert_transform(e2g))
        attrs = np.array([ATTRIBUTES.index(b['attribute_name']) if b['attribute_name'] else -1
                          for b in boxes], dtype=np.int64)
        attrs[::4] = -1  # "no attribute" -> the class default
        metas.append({'sample_token': tok, 'ego2global': e2g.tolist()})
        preds.append({'sample_token': tok, 'boxes': ego.astype(np.float32),
                      'scores': np.array([b['detection_score'] for b in boxes], np.float32),
                      'labels': np.array([DETECTION_CLASSES.index(b['detection_name']) for b in boxes]),
                      'attrs': attrs})
        if len(metas) == batch_size:
            out.append(({'metas': metas}, preds))
            metas, preds = [], []
    if metas:
        out.append(({'metas': metas}, preds))
    return out
