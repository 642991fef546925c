"""save_predictions -> tools/evaluate.py re-scores to the numbers the live metrics gave."""
import json
import os

import numpy as np
import pytest

from eval_tiny_world import ego_batches as _ego_batches, noisy_submission, write_tiny_world
from bevstack.evaluation import (BEVMapSegMetric, MotionMetric, NuScenesDetectionMetric,
                                 PredictionRecorder, format_leaderboard, save_predictions)
from bevstack.evaluation.predictions_io import SavedPredictionError, load_predictions

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_save_then_rescore_equals_live(tmp_path):
    import sys
    sys.path.insert(0, os.path.join(REPO, 'tools'))
    import evaluate as evaluate_tool
    root = str(tmp_path / 'world')
    gt_boxes, tokens = write_tiny_world(root, samples_per_scene=3, agents=20, seed=9)
    sub = noisy_submission(gt_boxes, tokens, seed=9)
    rng = np.random.default_rng(0)
    det = NuScenesDetectionMetric(data_root=root, version='v1.0-mini', eval_set='mini_val',
                                  cache_dir=str(tmp_path / 'c'))
    mseg, mot, rec = BEVMapSegMetric(), MotionMetric(), PredictionRecorder()
    for batch, preds in _ego_batches(root, sub):
        n = len(preds)
        batch['gt_map'] = (rng.random((n, 3, 20, 10)) < 0.3).astype(np.uint8)
        batch['gt_boxes'] = [p['boxes'][:5] for p in preds]
        batch['gt_labels'] = [p['labels'][:5] for p in preds]
        batch['gt_traj'] = [rng.normal(0, 2, (len(p['boxes'][:5]), 12, 2)) for p in preds]
        batch['gt_traj_mask'] = [rng.random((len(p['boxes'][:5]), 12)) < 0.8 for p in preds]
        for p in preds:
            p['map_probs'] = rng.random((3, 20, 10)).astype(np.float32)
            p['trajs'] = rng.normal(0, 2, (len(p['boxes']), 6, 12, 2)).astype(np.float32)
            p['traj_scores'] = rng.dirichlet(np.ones(6), len(p['boxes'])).astype(np.float32)
        for m in (det, mseg, mot, rec):
            m.process(batch, preds)
    live = {**det.compute(), **mseg.compute(), **mot.compute()}
    work = str(tmp_path / 'work')
    written = save_predictions(work, rec.predictions, rec.gts, det_metric=det)
    assert set(written) == {'det', 'map', 'motion'}
    again = evaluate_tool.main(['--work-dir', work, '--cache-dir', str(tmp_path / 'c')])
    for k, v in live.items():
        assert (np.isnan(v) and np.isnan(again[k])) or abs(v - again[k]) < 1e-6, k
    assert json.loads((tmp_path / 'work' / 'metrics.json').read_text())['det/NDS'] == again['det/NDS']
    table = format_leaderboard(again)
    assert 'Table I' in table and 'Table II' in table and 'Table III' in table
    # a changed protocol setting re-scores without inference
    other = evaluate_tool.main(['--work-dir', work, '--eval', 'map', '--map-threshold', '0.9'])
    assert other['map/mIoU'] < again['map/mIoU']


def test_bad_saved_files(tmp_path):
    with pytest.raises(FileNotFoundError, match='tools/test.py'):
        load_predictions(str(tmp_path))
    d = tmp_path / 'predictions'
    d.mkdir()
    np.savez(d / 'map.npz', classes=np.array(['a']), tokens=np.array(['t']))
    with pytest.raises(SavedPredictionError, match=r"missing arrays \['pred', 'gt', 'gt_width'\]"):
        load_predictions(str(tmp_path))
