"""The synthetic world loads in nuscenes-devkit and scores NDS 1.0 with the GT as predictions."""
import json

import numpy as np
import pytest
from nuscenes import NuScenes
from nuscenes.map_expansion.map_api import NuScenesMap
from nuscenes.utils import splits

from bevstack.constants import DETECTION_CLASSES, MAP_LOCATIONS


@pytest.fixture(scope='module')
def nusc(synthetic_root, synthetic_version):
    return NuScenes(synthetic_version, str(synthetic_root), verbose=False)


def test_devkit_loads_tables_and_splits(nusc):
    names = {s['name'] for s in nusc.scene}
    assert names & set(splits.mini_train) and names & set(splits.mini_val)
    assert names <= set(splits.mini_train) | set(splits.mini_val)
    for sample in nusc.sample:
        assert set(sample['data']) == {'LIDAR_TOP', 'CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT',
                                       'CAM_BACK', 'CAM_BACK_LEFT', 'CAM_BACK_RIGHT'}
        assert sample['anns'], 'every sample has annotations'
    cam = nusc.get('sample_data', nusc.sample[0]['data']['CAM_FRONT'])
    _, boxes, intrinsic = nusc.get_sample_data(cam['token'])
    assert np.asarray(intrinsic).shape == (3, 3) and len(boxes) > 0


def test_every_class_in_every_split(nusc):
    from nuscenes.eval.detection.utils import category_to_detection_name
    for split in ('mini_train', 'mini_val'):
        scene_names = set(getattr(splits, split))
        scenes = {s['token'] for s in nusc.scene if s['name'] in scene_names}
        found = {category_to_detection_name(a['category_name']) for a in nusc.sample_annotation
                 if nusc.get('sample', a['sample_token'])['scene_token'] in scenes and a['num_lidar_pts'] > 0}
        assert found == set(DETECTION_CLASSES), (split, set(DETECTION_CLASSES) - found)


def test_map_expansion_loads_and_answers(nusc, synthetic_root):
    locations = {log['location'] for log in nusc.log}
    assert locations <= set(MAP_LOCATIONS)
    for loc in locations:
        nmap = NuScenesMap(str(synthetic_root), loc)
        pose = nusc.get('ego_pose', nusc.get('sample_data', nusc.sample[0]['data']['LIDAR_TOP'])['ego_pose_token'])
        x, y = [pose['translation'][0], pose['translation'][1]] if loc == nusc.get(
            'log', nusc.scene[0]['log_token'])['location'] else nmap.canvas_edge
        x, y = (x, y) if loc == nusc.get('log', nusc.scene[0]['log_token'])['location'] else (x / 2, y / 2)
        recs = nmap.get_records_in_patch((x - 60, y - 60, x + 60, y + 60))
        for layer in ('road_segment', 'lane', 'ped_crossing', 'walkway', 'road_divider', 'stop_line'):
            assert recs[layer], (loc, layer)
        mask = nmap.get_map_mask((x, y, 60, 60), 0, ['drivable_area', 'ped_crossing', 'lane_divider',
                                                     'road_divider'], (240, 240))
        assert mask.shape == (4, 240, 240)
        assert 0.05 < mask[0].mean() < 0.95 and mask[1].any() and mask[3].any()
        assert np.asarray(nmap.discretize_centerlines(1.0)[0]).shape[1] == 3
        lane = recs['lane'][0]
        for conn in nmap.get_outgoing_lane_ids(lane):  # lane -> connector -> lane, end to start
            end = np.asarray(nmap.discretize_lanes([lane], 0.5)[lane])[-1]
            path = np.asarray(nmap.discretize_lanes([conn], 0.5)[conn])
            nxt = nmap.get_outgoing_lane_ids(conn)[0]
            assert np.allclose(path[0, :2], end[:2], atol=1e-3)
            assert np.allclose(path[-1, :2], np.asarray(nmap.discretize_lanes([nxt], 0.5)[nxt])[0, :2], atol=0.05)
    mask_rec = nusc.map[0]
    assert mask_rec['mask'].mask().mean() > 0  # the semantic-prior PNG exists and has road


def test_gt_as_prediction_scores_nds_one(nusc, tmp_path):
    from nuscenes.eval.common.loaders import add_center_dist, filter_eval_boxes, load_gt
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.data_classes import DetectionBox
    from nuscenes.eval.detection.evaluate import DetectionEval
    cfg = config_factory('detection_cvpr_2019')
    gt = filter_eval_boxes(nusc, add_center_dist(nusc, load_gt(nusc, 'mini_val', DetectionBox, verbose=False)),
                           cfg.class_range, verbose=False)
    results = {}
    for token in gt.sample_tokens:
        results[token] = []
        for box in gt[token]:
            rec = {k: np.asarray(v).tolist() if isinstance(v, (tuple, np.ndarray)) else v
                   for k, v in box.serialize().items()}
            rec['detection_score'] = 1.0
            results[token].append(rec)
    assert sum(map(len, results.values())) > 0
    sub = tmp_path / 'submission.json'
    sub.write_text(json.dumps({'meta': {'use_camera': True, 'use_lidar': False, 'use_radar': False,
                                        'use_map': False, 'use_external': False}, 'results': results}))
    ev = DetectionEval(nusc, cfg, str(sub), 'mini_val', str(tmp_path / 'eval'), verbose=False)
    summary = ev.main(plot_examples=0, render_curves=False)
    assert abs(summary['nd_score'] - 1.0) < 1e-6, summary['tp_errors']
    assert all(abs(ap - 1.0) < 1e-6 for ap in summary['mean_dist_aps'].values())
