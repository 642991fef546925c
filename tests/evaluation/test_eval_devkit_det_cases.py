"""Every case of the devkit's nuscenes/eval/detection/tests/test_algo.py run through bevstack's
evaluator: equal to the devkit's own computation and within the devkit test's tolerance of its
expected value."""
import random

import numpy as np
import pytest
from nuscenes.eval.detection.algo import calc_ap as dk_calc_ap, calc_tp as dk_calc_tp
from nuscenes.eval.detection.data_classes import DetectionMetricData
from nuscenes.eval.detection.tests.test_algo import TestAlgo, get_metric_data
from pyquaternion import Quaternion

from bevstack.evaluation.detection import DetBoxes, DetectionProtocol, evaluate_detection
from bevstack.evaluation.detection.accumulate import ClassCurve, calc_ap, calc_tp
from bevstack.evaluation.detection.boxes import ATTR_INDEX, CLASS_INDEX
from bevstack.evaluation.detection.protocol import TP_METRICS

# get_metric_data's defaults: note the zero quaternion, which the devkit scores as yaw 0
DEFAULTS = {'trans': (0, 0, 0), 'size': (1, 1, 1), 'rot': (0, 0, 0, 0), 'vel': (0, 0),
            'attr': 'vehicle.parked', 'score': -1.0, 'name': 'car'}


def _boxes(samples, tokens, with_scores):
    rows = [{**DEFAULTS, **b, 'tok': tokens.index(t)} for t, bs in samples.items() for b in bs]
    if not rows:
        return DetBoxes.empty(with_scores)
    rot = [list(r['rot'].elements) if isinstance(r['rot'], Quaternion) else r['rot'] for r in rows]
    return DetBoxes.from_quaternions(
        [r['tok'] for r in rows], [CLASS_INDEX[r['name']] for r in rows], [r['trans'] for r in rows],
        [r['size'] for r in rows], rot, [r['vel'] for r in rows], [ATTR_INDEX[r['attr']] for r in rows],
        [r['score'] for r in rows] if with_scores else None)


def ours(gts, preds, name='car', th=2.0):
    """(AP, {metric: TP error}) of class ``name`` at threshold ``th`` by evaluate_detection."""
    tokens = sorted(set(gts) | set(preds))
    res = evaluate_detection(_boxes(gts, tokens, False), _boxes(preds, tokens, True),
                             DetectionProtocol(dist_ths=(th,), dist_th_tp=th))
    return res.label_aps[name][th], res.label_tp_errors[name]


CAR1 = {'trans': (1, 1, 1), 'name': 'car', 'score': 1.0}
CAR2 = {'trans': (3, 3, 1), 'name': 'car', 'score': 0.7}
BIKE1 = {'trans': (5, 5, 1), 'name': 'bicycle', 'score': 1.0}
EMPTY = {'sample1': []}

AP_CASES = {  # TestAPSimple: (gts, preds, target AP)
    'no_gt': (EMPTY, {'sample1': [CAR1]}, 0.0),
    'no_pred': ({'sample1': [CAR1]}, EMPTY, 0.0),
    'no_gt_no_pred': (EMPTY, EMPTY, 0.0),
    'one_sample_perfect': ({'sample1': [CAR1]}, {'sample1': [CAR1]}, 1.0),
    'one_of_two': ({'sample1': [CAR1, CAR2]}, {'sample1': [CAR1]}, 0.4 / 0.9),
    'fp_lower_score': ({'sample1': [CAR1]}, {'sample1': [CAR1, CAR2]}, 1.0),
    'fp_higher_score': ({'sample1': [CAR2]}, {'sample1': [CAR1, CAR2]}, ((0.8 * 0.4) / 2) / (0.9 * 0.9)),
    'fp_other_class': ({'sample1': [CAR1]}, {'sample1': [CAR1, BIKE1]}, 1.0),
    'two_samples': ({'sample1': [CAR1], 'sample2': [CAR2]}, {'sample1': [CAR1], 'sample2': [CAR2]}, 1.0),
    'second_empty': ({'sample1': [CAR1], 'sample2': []}, {'sample1': [CAR1], 'sample2': []}, 1.0),
    'fn_in_other': ({'sample1': [CAR1], 'sample2': [CAR2]}, {'sample1': [CAR1], 'sample2': []}, 0.4 / 0.9),
}


@pytest.mark.parametrize('case', list(AP_CASES))
def test_ap_simple(case):
    gts, preds, target = AP_CASES[case]
    ap, _ = ours(gts, preds)
    theirs = dk_calc_ap(get_metric_data(gts, preds, 'car', 2.0), min_recall=0.1, min_precision=0.1)
    assert abs(ap - theirs) <= 1e-12
    assert abs(ap - target) <= 0.01  # the devkit test's tolerance (100-bin quantisation)


G1, G2, G3 = {'trans': (1, 1, 1)}, {'trans': (10, 10, 1), 'size': (2, 2, 2)}, {'trans': (20, 20, 1), 'size': (2, 4, 2)}
P1 = {'trans': (1, 1, 1), 'score': 1.0}
P2 = {'trans': (11, 10, 1), 'size': (2, 2, 2), 'score': 0.9}
P3 = {'trans': (100, 10, 1), 'size': (2, 2, 2), 'score': 0.8}
P4 = {'trans': (20, 20, 1), 'size': (2, 4, 2), 'score': 0.7}
P5 = {'trans': (21, 20, 1), 'size': (2, 4, 2), 'score': 0.7}
P4_TWO = {'trans': (21, 20, 1), 'size': (2, 4, 2), 'score': 0.7}  # test_two_imgs' pred4
TWO = ((0 + 0) / 2 + (0 + 0.5) / 2) / (2 * 0.9)
THREE = ((0 + 0) / 2 + (0 + 0.5) / 2 + (0.5 + 0.33) / 2) / (3 * 0.9)
S1 = 'sample1'

TP_CASES = {  # TestTPSimple: (gts, preds, target error, metrics)
    'no_positives_far': ({S1: [{'trans': (1, 1, 1), 'score': 1.0}]},
                         {S1: [{'trans': (3, 3, 1), 'score': 1.0}]}, 1.0, TP_METRICS),
    'no_positives_other_class': ({S1: [{'trans': (1, 1, 1), 'score': 1.0}]},
                                 {S1: [{'trans': (1, 1, 1), 'score': 1.0, 'name': 'bicycle',
                                        'attr': 'cycle.with_rider'}]}, 1.0, TP_METRICS),
    'perfect': ({S1: [{'trans': (1, 1, 1), 'score': 1.0}]}, {S1: [{'trans': (1, 1, 1), 'score': 1.0}]},
                0.0, TP_METRICS),
    'perfect_low_score': ({S1: [{'trans': (1, 1, 1), 'score': 1.0}]},
                          {S1: [{'trans': (1, 1, 1), 'score': 0.3}]}, 0.0, TP_METRICS),
    'one_img_off_by_1m': ({S1: [G2]}, {S1: [P2]}, 1.0, ('trans_err',)),
    'one_img_two': ({S1: [G1, G2]}, {S1: [P1, P2]}, TWO, ('trans_err',)),
    'one_img_two_plus_fp': ({S1: [G1, G2]}, {S1: [P1, P2, P3]}, TWO, ('trans_err',)),
    'one_img_three': ({S1: [G1, G2, G3]}, {S1: [P1, P2, P4]}, THREE, ('trans_err',)),
    'one_img_same_error': ({S1: [G2, G3]}, {S1: [P2, P5]}, 1.0, ('trans_err',)),
    'two_imgs_one': ({S1: [G2]}, {S1: [P2]}, 1.0, ('trans_err',)),
    'two_imgs_two': ({S1: [G1], 'sample2': [G2]}, {S1: [P1], 'sample2': [P2]}, TWO, ('trans_err',)),
    'two_imgs_fp_and_empty': ({S1: [G1], 'sample2': [G2], 'sample3': []},
                              {S1: [P1], 'sample2': [P2, P3], 'sample3': []}, TWO, ('trans_err',)),
    'two_imgs_same_error': ({S1: [G2, G3], 'sample2': [G3]}, {S1: [P2], 'sample2': [P4_TWO]}, 1.0,
                            ('trans_err',)),
}


@pytest.mark.parametrize('case', list(TP_CASES))
def test_tp_simple(case):
    gts, preds, target, metrics = TP_CASES[case]
    _, errs = ours(gts, preds)
    md = get_metric_data(gts, preds, 'car', 2.0)
    for m in metrics:
        theirs = dk_calc_tp(md, min_recall=0.1, metric_name=m)
        assert abs(errs[m] - theirs) <= 1e-12, m
        assert abs(errs[m] - target) <= 0.01, m  # the devkit test's tolerance


def test_nd_score():
    """TestAlgo.test_nd_score: the devkit's random boxes (its seeds, non-unit quaternions), every
    class matched at 2 m for all four thresholds as that test does -> its expected NDS."""
    random.seed(42)
    np.random.seed(42)
    gt_rows, pred_rows = [], []
    for ci, name in enumerate(TestAlgo.cfg.class_names):
        gt, pred = TestAlgo._mock_results(30, 3, 25, name)
        gt_rows += [(int(b.sample_token), b) for b in gt.all]
        pred_rows += [(int(b.sample_token), b) for b in pred.all]

    def boxes(rows, with_scores):
        rows = sorted(rows, key=lambda r: r[0])  # by sample, stable
        bs = [b for _, b in rows]
        return DetBoxes.from_quaternions(
            [s for s, _ in rows], [CLASS_INDEX[b.detection_name] for b in bs],
            [b.translation for b in bs], [b.size for b in bs], [b.rotation for b in bs],
            [b.velocity for b in bs], [ATTR_INDEX[b.attribute_name] for b in bs],
            [b.detection_score for b in bs] if with_scores else None)
    res = evaluate_detection(boxes(gt_rows, False), boxes(pred_rows, True),
                             DetectionProtocol(dist_ths=(2.0,), dist_th_tp=2.0))
    assert abs(res.nd_score - 0.08606662159639042) <= 1e-12


def _curve(md):
    return ClassCurve(md.recall, md.precision, md.confidence, {m: getattr(md, m) for m in TP_METRICS})


def test_calc_tp_min_recall_above_reached():
    """TestAlgo.test_calc_tp: min_recall 1 -> error 1; other recalls equal to the devkit."""
    random.seed(42)
    np.random.seed(42)
    md = DetectionMetricData.random_md()
    assert calc_tp(_curve(md), min_recall=1, metric='trans_err') == 1.0
    for r in (0.0, 0.1, 0.5):
        for m in TP_METRICS:
            assert abs(calc_tp(_curve(md), r, m) - dk_calc_tp(md, r, m)) <= 1e-12


@pytest.mark.parametrize('min_recall,min_precision', [(-0.5, 0.4), (0.5, -0.8), (0.7, 1), (1.2, 0)])
def test_calc_ap_bad_limits(min_recall, min_precision):
    """TestAlgo.test_calc_ap: the devkit asserts; bevstack's calc_ap and protocol raise ValueError."""
    random.seed(42)
    np.random.seed(42)
    md = DetectionMetricData.random_md()
    with pytest.raises(AssertionError):
        dk_calc_ap(md, min_recall, min_precision)
    with pytest.raises(ValueError, match='min_precision'):
        calc_ap(_curve(md), min_recall, min_precision)
    with pytest.raises(ValueError, match='min_precision'):
        DetectionProtocol(min_recall=min_recall, min_precision=min_precision)
    assert abs(calc_ap(_curve(md), 0.1, 0.1) - dk_calc_ap(md, 0.1, 0.1)) <= 1e-12
