"""NuScenesDetectionMetric: ego-frame batch predictions -> same numbers as the devkit on its file."""
import json
import os

import numpy as np
import pytest

from eval_devkit_helpers import assert_summaries_equal
from eval_tiny_world import noisy_submission, write_tiny_world
from bevstack.constants import ATTRIBUTES, DETECTION_CLASSES
from bevstack.geometry import boxes_transform, invert_transform, make_transform, quat_to_yaw
from bevstack.registry import METRICS
import bevstack.evaluation  # noqa: F401  (registers the metrics)


def _ego_batches(root, sub, batch_size=3):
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


@pytest.fixture(scope='module')
def world(tmp_path_factory):
    root = str(tmp_path_factory.mktemp('metricworld'))
    gt_boxes, tokens = write_tiny_world(root, samples_per_scene=4, agents=30, seed=5)
    return root, noisy_submission(gt_boxes, tokens, seed=4)


def test_metric_equals_devkit_on_its_submission(world, tmp_path):
    from nuscenes import NuScenes
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    root, sub = world
    metric = METRICS.build(dict(type='NuScenesDetectionMetric', data_root=root, version='v1.0-mini',
                                eval_set='mini_val', cache_dir=str(tmp_path / 'cache')))
    for batch, preds in _ego_batches(root, sub):
        metric.process(batch, preds)
    flat = metric.compute()
    path = metric.format_results(str(tmp_path / 'results.json'))
    nusc = NuScenes(version='v1.0-mini', dataroot=root, verbose=False)
    theirs = DetectionEval(nusc, config_factory('detection_cvpr_2019'), path, 'mini_val',
                           str(tmp_path / 'dk'), verbose=False).main(render_curves=False)
    assert_summaries_equal(metric.result.summary(), theirs)
    assert abs(flat['det/NDS'] - theirs['nd_score']) < 1e-6
    assert abs(flat['det/AP/car'] - theirs['mean_dist_aps']['car']) < 1e-6
    assert {'det/mAP', 'det/mATE', 'det/mASE', 'det/mAOE', 'det/mAVE', 'det/mAAE'} <= set(flat)


def test_metric_errors_on_missing_samples(world, tmp_path):
    root, sub = world
    metric = METRICS.build(dict(type='NuScenesDetectionMetric', data_root=root, version='v1.0-mini',
                                eval_set='mini_val', cache_dir=str(tmp_path / 'cache')))
    batch, preds = _ego_batches(root, sub)[0]
    metric.process(batch, preds)
    with pytest.raises(ValueError, match='no predictions processed for sample'):
        metric.compute()
    metric.allow_missing = True
    assert 0 <= metric.compute()['det/NDS'] <= 1
