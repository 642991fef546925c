"""Hand-computed cases for map IoU, motion and semantic metrics; agreement with the devkit's
prediction metrics."""
import numpy as np
import pytest

from bevstack.evaluation.map_seg import BEVMapSegMetric, quantize_probs
from bevstack.evaluation.motion import MotionMetric, min_ade_k, min_fde_k, miss_top_k
from bevstack.evaluation.semantic import BEVSemanticMetric, confusion_matrix, iou_scores


# ----------------------------------------------------------------------------- map
def test_map_iou_summed_over_split_not_averaged():
    m = BEVMapSegMetric(classes=('a', 'b'), threshold=0.5)
    # sample 1: class a: pred 2 cells, gt 1 cell overlapping -> I=1, U=2 ; class b: empty both
    p1 = np.zeros((2, 2, 2)); p1[0, 0, 0] = p1[0, 0, 1] = 0.9
    g1 = np.zeros((2, 2, 2), np.uint8); g1[0, 0, 0] = 1
    # sample 2: class a: pred 0, gt 2 -> I=0, U=2 ; class b: pred 1 == gt 1 -> I=1, U=1
    p2 = np.zeros((2, 2, 2)); p2[1, 1, 1] = 0.6
    g2 = np.zeros((2, 2, 2), np.uint8); g2[0, 1, :] = 1; g2[1, 1, 1] = 1
    m.process({'gt_map': [g1, g2]}, [{'map_probs': p1}, {'map_probs': p2}])
    out = m.compute()
    assert out['map/IoU/a'] == pytest.approx(1 / 4)          # (1 + 0) / (2 + 2), not mean(1/2, 0)
    assert out['map/IoU/b'] == pytest.approx(1.0)
    assert out['map/mIoU'] == pytest.approx(0.625)


def test_map_threshold_is_inclusive_and_quantised():
    q = quantize_probs(np.array([0.5, 0.498, 0.502]))
    assert q.tolist() == [128, 127, 128]
    m = BEVMapSegMetric(classes=('a',), threshold=0.5, sweep=(0.3, 0.7))
    probs = np.array([[[0.5, 0.4, 0.8, 0.1]]])              # (1, 1, 4)
    gt = np.array([[[1, 1, 1, 0]]], np.uint8)
    m.add(quantize_probs(probs), gt)
    out = m.compute()
    assert out['map/IoU/a'] == pytest.approx(2 / 3)          # 0.5 and 0.8 on; 0.4 off
    assert out['map/IoU@0.30/a'] == pytest.approx(1.0)
    assert out['map/IoU@0.70/a'] == pytest.approx(1 / 3)
    assert out['map/IoU_max/a'] == pytest.approx(1.0)


def test_map_argmax_protocol():
    m = BEVMapSegMetric(classes=('a', 'b'), threshold=0.5, protocol='argmax')
    probs = np.zeros((2, 1, 3))
    probs[:, 0, 0] = [0.9, 0.8]      # both high: argmax -> a only
    probs[:, 0, 1] = [0.2, 0.3]      # below threshold: background
    probs[:, 0, 2] = [0.6, 0.7]      # -> b
    gt = np.zeros((2, 1, 3), np.uint8)
    gt[:, 0, 0] = [1, 1]             # multi-hot GT cell
    gt[1, 0, 2] = 1
    m.add(quantize_probs(probs), gt)
    out = m.compute()
    assert out['map/IoU/a'] == pytest.approx(1.0)
    assert out['map/IoU/b'] == pytest.approx(1 / 2)          # cell 2 hit; cell 0 GT missed
    assert out['map/threshold/IoU/b'] == pytest.approx(1.0)  # binary: b on at cells 0 and 2
    with pytest.raises(ValueError, match='protocol'):
        BEVMapSegMetric(protocol='mean')


# ----------------------------------------------------------------------------- motion
def _rand_case(seed, n=20, m=6, t=12):
    rng = np.random.default_rng(seed)
    gt = np.cumsum(rng.normal(0, 1, (n, t, 2)), 1)
    trajs = gt[:, None] + rng.normal(0, 1.5, (n, m, t, 2)).cumsum(2) * 0.3
    probs = rng.random((n, m))
    probs[0] = 0.5  # all tied: the devkit ranks the last mode first
    return trajs, gt, probs


@pytest.mark.parametrize('k', [1, 3, 6, 10])
def test_agent_metrics_equal_devkit(k):
    from nuscenes.eval.prediction import metrics as dk
    trajs, gt, probs = _rand_case(k)
    stacked = np.repeat(gt[:, None], trajs.shape[1], 1)
    kk = min(k, trajs.shape[1]) - 1
    np.testing.assert_allclose(min_ade_k(trajs, gt, probs, k), dk.min_ade_k(trajs, stacked, probs)[:, kk])
    np.testing.assert_allclose(min_fde_k(trajs, gt, probs, k), dk.min_fde_k(trajs, stacked, probs)[:, kk])
    for tol in (1.0, 2.0, 4.0):
        theirs = dk.miss_rate_top_k(trajs, stacked, probs, tol)[:, kk].astype(bool)
        np.testing.assert_array_equal(miss_top_k(trajs, gt, probs, k, tol), theirs)


def test_agent_metrics_by_hand_with_mask():
    gt = np.array([[[0, 0], [1, 0], [2, 0], [9, 9]]], float)
    mask = np.array([[True, True, True, False]])
    trajs = np.zeros((1, 2, 4, 2))
    trajs[0, 0] = [[0, 1], [1, 1], [2, 1], [0, 0]]      # 1 m off everywhere valid
    trajs[0, 1] = [[0, 0], [1, 0], [5, 0], [9, 9]]      # exact then 3 m off at the last valid step
    probs = np.array([[0.4, 0.6]])
    assert min_ade_k(trajs, gt, probs, 1, mask)[0] == pytest.approx(1.0)     # only mode 1: 3/3
    assert min_ade_k(trajs, gt, probs, 2, mask)[0] == pytest.approx(1.0)
    assert min_fde_k(trajs, gt, probs, 1, mask)[0] == pytest.approx(3.0)
    assert min_fde_k(trajs, gt, probs, 2, mask)[0] == pytest.approx(1.0)
    assert miss_top_k(trajs, gt, probs, 1, 2.0, mask)[0]                      # 3 m max error
    assert not miss_top_k(trajs, gt, probs, 2, 2.0, mask)[0]
    # exactly at the tolerance: a miss for the devkit (>=), not for UniAD (>)
    assert miss_top_k(trajs[:, :1], gt, probs[:, :1], 1, 1.0, mask, inclusive=True)[0]
    assert not miss_top_k(trajs[:, :1], gt, probs[:, :1], 1, 1.0, mask, inclusive=False)[0]


def test_motion_metric_matching_and_epa():
    t = 3
    gt = dict(boxes=np.array([[0, 0, 0, 2, 4, 1.5, 0, 0, 0], [10, 0, 0, 2, 4, 1.5, 0, 0, 0],
                              [20, 5, 0, .6, .6, 1.7, 0, 0, 0]], float),
              labels=np.array([0, 0, 5]),            # car, car, pedestrian
              traj=np.array([[[1, 0], [2, 0], [3, 0]]] * 3, float),
              traj_mask=np.ones((3, t), bool))
    trajs = np.zeros((4, 2, t, 2))
    trajs[0, 0] = [[1, 0], [2, 0], [3, 0]]           # perfect mode for GT 0
    trajs[1, :] = [[0, 0], [0, 0], [0, 0]]           # GT 1: stands still -> FDE 3
    pred = dict(boxes=np.array([[0.5, 0, 0] + [0] * 6, [10, 1.9, 0] + [0] * 6,
                                [30, 0, 0] + [0] * 6, [0.4, 0, 0] + [0] * 6], float),
                labels=np.array([1, 0, 0, 0]),       # truck counts as the car group
                scores=np.array([0.9, 0.8, 0.7, 0.6]), trajs=trajs,
                traj_scores=np.full((4, 2), 0.5))
    m = MotionMetric(k=6)
    m.add(gt, pred)
    out = m.compute()
    # matched: pred0->GT0 (ADE 0.5: offset 0.5 m), pred1->GT1 (ADE mean(1,2,3)+... see below)
    ade0 = 0.5
    d1 = np.hypot(np.array([1, 2, 3]), 1.9)          # stand-still at y=1.9 vs GT line y=0
    assert out['motion/car/num_matched'] == 2 and out['motion/car/num_gt'] == 2
    assert out['motion/minADE'] == pytest.approx((ade0 + d1.mean()) / 2)
    assert out['motion/minFDE'] == pytest.approx((0.5 + d1[-1]) / 2)
    assert out['motion/MR'] == pytest.approx(0.5)
    # EPA: 1 trajectory TP (FDE 0.5 < 2), FPs: pred2 and pred3 -> (1 - 0.5 * 2) / 2
    assert out['motion/EPA'] == pytest.approx(0.0)
    assert np.isnan(out['motion/pedestrian/minADE']) and out['motion/pedestrian/EPA'] == 0
    assert out['motion/minADE_zero_motion'] == pytest.approx(
        (np.hypot(np.array([1, 2, 3]) - 0.5, 0).mean() + d1.mean()) / 2)


# ----------------------------------------------------------------------------- semantic
def test_semantic_by_hand():
    gt = np.array([[0, 0, 1, 1], [2, 2, 255, 0]])
    pred = np.array([[0, 1, 1, 1], [2, 0, 2, 0]])
    conf = confusion_matrix(pred, gt, 3)
    assert conf.tolist() == [[2, 1, 0], [0, 2, 0], [1, 0, 1]]
    s = iou_scores(conf)
    np.testing.assert_allclose(s['iou'], [2 / 4, 2 / 3, 1 / 2])  # union of class 0: 3 + 3 - 2
    assert s['mIoU'] == pytest.approx((2 / 4 + 2 / 3 + 1 / 2) / 3)
    assert s['FWIoU'] == pytest.approx(3 / 7 * 2 / 4 + 2 / 7 * 2 / 3 + 2 / 7 * 1 / 2)
    m = BEVSemanticMetric(num_classes=3)
    m.add(pred, gt, elev_pred=np.array([1.0, 2.0, 5.0]), elev_gt=np.array([1.5, np.nan, 4.0]),
          elev_valid=np.array([True, True, False]))
    out = m.compute()
    assert out['sem/mIoU'] == pytest.approx(s['mIoU']) and out['sem/elevation_MAE'] == pytest.approx(0.5)
