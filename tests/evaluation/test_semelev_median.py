"""The per-cell train-median elevation baseline (issue 24 sec. 6): the map, its cache, the metric's
MAE_median_baseline rows and the Table II column."""
import os

import numpy as np
import pytest

from bevstack.datasets import RobotBEVDataset
from bevstack.datasets.bev_labels import cached_median_elevation, median_elevation
from bevstack.datasets.errors import DataError
from bevstack.evaluation import SemanticElevationMetric, format_leaderboard

NAN = np.nan


def _write(folder, token, elev):
    np.savez(os.path.join(folder, f'{token}.npz'), elev_max_ground=np.asarray(elev, np.float32))


def test_median_is_per_cell_and_fills_never_valid_cells(tmp_path):
    _write(tmp_path, 'a', [[0.0, 1.0], [NAN, NAN]])
    _write(tmp_path, 'b', [[0.2, NAN], [NAN, 3.0]])
    _write(tmp_path, 'c', [[0.4, 2.0], [NAN, 3.0]])
    out = median_elevation([str(tmp_path / f'{t}.npz') for t in 'abc'])
    # the never-valid cell gets the median of all 7 valid values (0, 0.2, 0.4, 1, 2, 3, 3): 1.0
    np.testing.assert_allclose(out, [[0.2, 1.5], [1.0, 3.0]])
    with pytest.raises(DataError, match='missing.npz does not exist'):
        median_elevation([str(tmp_path / 'missing.npz')])


def test_cache_is_reused_for_the_same_tokens_and_redone_for_others(tmp_path):
    _write(tmp_path, 'a', [[1.0]])
    _write(tmp_path, 'b', [[3.0]])
    assert cached_median_elevation(str(tmp_path), ['a', 'b'])[0, 0] == pytest.approx(2.0)
    assert (tmp_path / 'median_elevation_train.npz').is_file()
    _write(tmp_path, 'b', [[5.0]])  # the cache made from a + b still answers for a + b
    assert cached_median_elevation(str(tmp_path), ['b', 'a'])[0, 0] == pytest.approx(2.0)
    assert cached_median_elevation(str(tmp_path), ['b'])[0, 0] == pytest.approx(5.0)
    (tmp_path / 'params.json').write_text('{}')  # relabelled after the cache: recomputed
    os.utime(tmp_path / 'params.json', (2e9, 2e9))
    assert cached_median_elevation(str(tmp_path), ['a', 'b'])[0, 0] == pytest.approx(3.0)


def test_metric_scores_the_train_median_on_both_rows(robot_labels, robot_root):
    label_dir, _ = robot_labels
    test = RobotBEVDataset(str(robot_root), 'v1.0-mini', 'test')
    train = RobotBEVDataset(str(robot_root), 'v1.0-mini', 'train')
    stack = np.stack([np.load(label_dir / f"{r['token']}.npz")['elev_max_ground'] for r in train.infos])
    expected = median_elevation([str(label_dir / f"{r['token']}.npz") for r in train.infos])
    seen = np.isfinite(stack).any(0)
    np.testing.assert_allclose(expected[seen], np.nanmedian(stack[:, seen], 0))
    metric = SemanticElevationMetric(test, num_classes=5, median_baseline='train')
    np.testing.assert_allclose(metric.baseline, expected)
    batch, preds = dict(gt_sem=[], gt_elev=[], metas=[]), []
    for rec in test.infos:
        with np.load(label_dir / f"{rec['token']}.npz") as lab:
            batch['gt_sem'].append(lab['semantic'])
            batch['gt_elev'].append(lab['elev_max_ground'])
        batch['metas'].append(dict(in_train=rec['in_train']))
        preds.append(dict(sem_labels=np.zeros((200, 200), np.int64), elev=expected))
    metric.process(batch, preds)
    out = metric.compute()
    for row in ('in', 'out'):  # the model predicting the median map scores exactly the baseline
        assert out[f'semelev/MAE_median_baseline_{row}'] == pytest.approx(out[f'semelev/MAE_{row}'])
        assert out[f'semelev/MAE_{row}'] > 0
    with pytest.raises(ValueError, match='needs a dataset with median_elevation'):
        SemanticElevationMetric(None, num_classes=5, median_baseline='train')


def test_metric_baseline_reads_the_datasets_own_label_dir(robot_labels, robot_root, tmp_path):
    label_dir, _ = robot_labels
    train = RobotBEVDataset(str(robot_root), 'v1.0-mini', 'train')
    for rec in train.infos:  # a second label set: every train elevation one metre higher
        with np.load(label_dir / f"{rec['token']}.npz") as lab:
            _write(tmp_path, rec['token'], lab['elev_max_ground'] + 1.0)
    expected = median_elevation([str(label_dir / f"{r['token']}.npz") for r in train.infos]) + 1.0
    test = RobotBEVDataset(str(robot_root), 'v1.0-mini', 'test', label_dir=str(tmp_path))
    np.testing.assert_allclose(SemanticElevationMetric(test, num_classes=5, median_baseline='train').baseline,
                               expected, atol=1e-5)
    told = SemanticElevationMetric(test, num_classes=5, median_baseline='train', label_dir=str(label_dir))
    np.testing.assert_allclose(told.baseline, expected - 1.0, atol=1e-5)


def test_table_two_has_the_median_column_when_scored():
    text = format_leaderboard({'semelev/frames_in': 2.0, 'semelev/MAE_in': 0.1, 'semelev/MAE_median_baseline_in': 0.4,
                               'semelev/frames_out': 1.0})
    header = [ln for ln in text.splitlines() if 'frames' in ln and 'mIoU' in ln][0]
    assert 'MAE median (m)' in header and '0.4000' in text
