"""DrivableSegMetric on a hand-computed confusion (issue 25 section 7)."""
import math

import numpy as np
import pytest
import torch

from bevstack.evaluation import DrivableSegMetric

GT = np.array([[1, 1, 1, 2, 2, 0, 0, 0, 0, 255]])
PRED = np.array([[1, 1, 0, 2, 1, 0, 0, 2, 1, 1]])


def test_scores_of_a_hand_computed_confusion():
    """road: TP 2, FP 2 (pixels 4, 8), FN 1 -> IoU 2/5, P 1/2, R 2/3; semi-road: TP 1, FP 1, FN 1."""
    m = DrivableSegMetric()
    m.process(dict(gt_seg=torch.from_numpy(GT)[None], metas=[dict(subset='flat')]),
              [dict(seg_labels=torch.from_numpy(PRED))])
    r = m.compute()
    f1_road = 2 * 0.5 * (2 / 3) / (0.5 + 2 / 3)
    assert r['drivable/IoU_road'] == pytest.approx(0.4)
    assert (r['drivable/P_road'], r['drivable/R_road'], r['drivable/F1_road']) == pytest.approx((0.5, 2 / 3, f1_road))
    assert r['drivable/IoU_semi_road'] == pytest.approx(1 / 3) and r['drivable/F1_semi_road'] == pytest.approx(0.5)
    assert r['drivable/mP'] == pytest.approx(0.5) and r['drivable/mR'] == pytest.approx((2 / 3 + 0.5) / 2)
    assert r['drivable/mF1'] == pytest.approx((f1_road + 0.5) / 2)
    assert r['drivable/IoU_road_flat'] == pytest.approx(0.4) and 'drivable/IoU_road_nondrivable' not in r
    assert 'drivable/IoU_road_rejection' not in r


def test_merge_summed_split_image_means_and_table():
    merged = DrivableSegMetric(merge=True)
    merged.add(PRED, GT, 'nondrivable')
    assert merged.compute()['drivable/IoU_road'] == pytest.approx(4 / 7)  # road U semi-road
    m = DrivableSegMetric()
    m.add(PRED, GT, 'nondrivable')
    m.add(GT.clip(0, 2) * (GT != 255), GT, 'nondrivable')  # a perfect second image
    m.add(PRED, GT, 'nondrivable', variant='_rejection')
    r = m.compute()
    assert r['drivable/IoU_road'] == pytest.approx(5 / 8)  # (2 + 3) / (5 + 3): the split's summed confusion
    assert r['drivable/IoU_road_image_mean'] == pytest.approx((0.4 + 1.0) / 2)
    assert r['drivable/IoU_road_nondrivable_rejection'] == pytest.approx(0.4)
    table = m.format_table(r)
    assert 'without rejection' in table and 'with rejection' in table and '62.50' in table
    with pytest.raises(ValueError, match='shapes differ'):
        m.add(PRED[:, :5], GT)
    assert math.isnan(DrivableSegMetric().compute().get('drivable/IoU_road', float('nan')))
