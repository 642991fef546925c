"""motion/off_road_rate against the devkit's OffRoadRate on the synthetic world's maps (which the
devkit's NuScenesMap reads): the drawn mask and every prediction's rate are the devkit's."""
import glob
import json
import os
from unittest.mock import MagicMock, patch

import numpy as np
import pytest

from bevstack.evaluation.motion import MotionMetric
from bevstack.evaluation.off_road import OffRoad


def _town(root):
    path = sorted(glob.glob(os.path.join(root, 'maps', 'expansion', '*.json')))[0]
    with open(path) as f:
        edge = json.load(f)['canvas_edge']
    return os.path.basename(path)[:-5], int(np.ceil(edge[0])), int(np.ceil(edge[1]))


def _devkit_mask(root, location, w, h):
    """get_map_mask over [0, w] x [0, h] m: the devkit's whole-map mask cut to the town."""
    from nuscenes.map_expansion.map_api import NuScenesMap
    nmap = NuScenesMap(dataroot=root, map_name=location)
    return nmap.get_map_mask([w / 2, h / 2, h, w], 0, ['drivable_area'], None)[0]


def _forecasts(w, h, n=60, seed=0):
    """(n, 6, 12, 2) global forecasts: straight, curved, still and far-off ones."""
    rng = np.random.default_rng(seed)
    start = rng.uniform([0.1 * w, 0.1 * h], [0.9 * w, 0.9 * h], (n, 1, 1, 2))
    heading = rng.uniform(-np.pi, np.pi, (n, 6, 1))
    turn = rng.normal(0, 0.05, (n, 6, 1)) * np.arange(12)
    speed = rng.choice([0.0, 0.5, 3.0], (n, 6, 1))
    step = speed[..., None] * np.stack([np.cos(heading + turn), np.sin(heading + turn)], -1)
    trajs = start + np.cumsum(step, axis=2)
    trajs[0, 0] = [[-5.0, 3.0]] * 12  # outside the map
    return trajs


@pytest.fixture(scope='module')
def town(synthetic_root):
    location, w, h = _town(synthetic_root)
    return synthetic_root, location, w, h, _devkit_mask(synthetic_root, location, w, h)


def test_mask_equals_get_map_mask(town):
    root, location, w, h, theirs = town
    ours = OffRoad(root).mask(location).window(0, 10 * h, 0, 10 * w)
    assert theirs.shape == ours.shape and 0.05 < theirs.mean() < 0.95
    np.testing.assert_array_equal(ours, theirs)


def test_rate_equals_devkit_off_road_rate(town):
    from nuscenes.eval.prediction import metrics
    from nuscenes.eval.prediction.data_classes import Prediction
    root, location, w, h, mask = town
    trajs = _forecasts(w, h)
    with patch.object(metrics.OffRoadRate, 'load_drivable_area_masks', return_value={location: mask}):
        helper = MagicMock()
        helper.get_map_name_from_sample_token.return_value = location
        dk = metrics.OffRoadRate(helper, [metrics.RowMean()])
        theirs = np.array([dk(np.array([]), Prediction('i', 's', t, np.full(6, 1 / 6)))[0] for t in trajs])
    ours = OffRoad(root).modes_off_road(trajs, location).mean(1)
    np.testing.assert_array_equal(ours, theirs)
    assert (theirs == 0).any() and (theirs == 1).any() and ((theirs > 0) & (theirs < 1)).any()


def test_motion_metric_reports_off_road_rate(town):
    """MotionMetric: ego-frame forecasts + meta (location, ego2global) -> the same rate."""
    root, location, w, h, _ = town
    trajs = _forecasts(w, h, n=8, seed=1)
    yaw, t = 0.7, np.array([w / 3, h / 2, 0.0])
    e2g = np.eye(4)
    e2g[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    e2g[:3, 3] = t
    ego = (trajs - t[:2]) @ e2g[:2, :2]              # global -> ego (rotation only about z)
    centers = ego[:, 0, 0]
    boxes = np.zeros((8, 9))
    boxes[:, :2] = centers
    gt = dict(boxes=boxes, labels=np.zeros(8, int), traj=ego[:, 0] - centers[:, None],
              traj_mask=np.ones((8, 12), bool))
    pred = dict(boxes=boxes, labels=np.zeros(8, int), scores=np.linspace(1, .5, 8),
                trajs=ego - centers[:, None, None], traj_scores=np.full((8, 6), 1 / 6))
    metric = MotionMetric(map_root=root)
    metric.add(gt, pred, dict(location=location, ego2global=e2g))
    out = metric.compute()
    expected = OffRoad(root).modes_off_road(trajs, location).mean(1).mean()
    assert out['motion/off_road_rate'] == pytest.approx(expected, abs=1e-12)
    assert 0 < expected < 1
    no_meta = MotionMetric(map_root=root)
    no_meta.add(gt, pred)
    assert 'motion/off_road_rate' not in no_meta.compute()


def test_saved_motion_rescores_the_same_off_road_rate(town, tmp_path):
    """PredictionRecorder keeps location/ego2global in motion.npz; re-scoring gives the rate."""
    from bevstack.evaluation import PredictionRecorder, save_predictions
    from bevstack.evaluation.predictions_io import load_motion_predictions
    from bevstack.evaluation.rescore import rescore_motion
    root, location, w, h, _ = town
    trajs = _forecasts(w, h, n=6, seed=2)
    centers = trajs[:, 0, 0]
    boxes = np.zeros((6, 9))
    boxes[:, :2] = centers
    batch = dict(gt_boxes=[boxes], gt_labels=[np.zeros(6, int)], gt_traj=[trajs[:, 0] - centers[:, None]],
                 gt_traj_mask=[np.ones((6, 12), bool)],
                 metas=[dict(sample_token='s0', location=location, ego2global=np.eye(4).tolist())])
    preds = [dict(sample_token='s0', boxes=boxes, labels=np.zeros(6, int), scores=np.linspace(1, .5, 6),
                  trajs=trajs - centers[:, None, None], traj_scores=np.full((6, 6), 1 / 6))]
    live, rec = MotionMetric(map_root=root), PredictionRecorder()
    for m in (live, rec):
        m.process(batch, preds)
    expected = live.compute()['motion/off_road_rate']
    path = save_predictions(str(tmp_path), rec.predictions, rec.gts)['motion']
    again = rescore_motion(load_motion_predictions(path), map_root=root)
    assert again['motion/off_road_rate'] == expected and 0 < expected < 1


def test_table_three_prints_off_road_rate():
    from bevstack.evaluation import format_leaderboard
    keys = ('minADE', 'minFDE', 'MR', 'EPA', 'minADE_zero_motion')
    metrics = {'motion/minADE': 1.0, **{f'motion/car/{k}': 1.0 for k in keys},
               'motion/car/off_road_rate': 0.125, **{f'motion/pedestrian/{k}': 2.0 for k in keys}}
    table = format_leaderboard(metrics)
    car, ped = [line for line in table.splitlines() if line.strip().startswith(('car', 'pedestrian'))]
    assert 'off-road' in table and car.endswith('0.1250') and ped.endswith('n/a')
