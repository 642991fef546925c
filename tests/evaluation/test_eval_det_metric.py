"""NuScenesDetectionMetric: ego-frame batch predictions -> same numbers as the devkit on its file."""
import pytest

from eval_devkit_helpers import assert_summaries_equal
from eval_tiny_world import ego_batches as _ego_batches, noisy_submission, write_tiny_world
from bevstack.registry import METRICS
import bevstack.evaluation  # noqa: F401  (registers the metrics)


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


def test_metric_built_from_a_dataset_scores_its_samples(world, tmp_path):
    from types import SimpleNamespace
    root, sub = world
    batch, preds = _ego_batches(root, sub)[0]
    ds = SimpleNamespace(data_root=root, version='v1.0-mini', split='mini_val',
                         infos=[{'token': m['sample_token']} for m in batch['metas']])
    metric = METRICS.build(dict(type='NuScenesDetectionMetric', cache_dir=str(tmp_path / 'c')),
                           dataset=ds)
    metric.process(batch, preds)
    out = metric.compute()  # the dataset's samples only: no missing-sample error
    assert 0 < out['det/mAP'] <= 1
    from bevstack.registry import BuildError
    with pytest.raises(BuildError, match='needs dataset='):
        METRICS.build(dict(type='NuScenesDetectionMetric'))
