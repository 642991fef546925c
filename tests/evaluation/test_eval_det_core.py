"""The vectorised detection core against the devkit's accumulate / calc_ap / calc_tp."""
import numpy as np
import pytest

from eval_devkit_helpers import (assert_summaries_equal, devkit_metrics, random_scene,
                                 to_detboxes, to_evalboxes)
from bevstack.evaluation.detection import DetectionProtocol, evaluate_detection


def _compare(gts, preds, tokens):
    theirs, mds = devkit_metrics(to_evalboxes(gts, tokens, True), to_evalboxes(preds, tokens, False))
    ours = evaluate_detection(to_detboxes(gts, tokens, True), to_detboxes(preds, tokens, False),
                              keep_curves=True)
    assert_summaries_equal(ours.summary(), theirs.serialize())
    for key, md in mds.items():  # the whole curves, not only their summaries
        cur = ours.curves[key]
        np.testing.assert_allclose(cur.precision, md.precision, atol=1e-9, err_msg=str(key))
        np.testing.assert_allclose(cur.confidence, md.confidence, atol=1e-12, err_msg=str(key))
    return ours


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_random_scenes_equal_devkit(seed):
    ours = _compare(*random_scene(seed))
    assert 0.05 < ours.mean_ap < 1


def test_ties_in_score_and_duplicates():
    gts, preds, tokens = random_scene(7, dup=0.9, tie_scores=True)
    # exact duplicates of a prediction (same box, same score) as well
    preds = preds + [dict(p) for p in preds[::3]]
    preds.sort(key=lambda p: tokens.index(p['sample_token']))
    _compare(gts, preds, tokens)


def test_class_without_gt_and_class_without_predictions():
    gts, preds, tokens = random_scene(3, classes=('car', 'pedestrian', 'barrier'))
    preds = [p for p in preds if p['detection_name'] != 'pedestrian']
    preds += [dict(preds[0], detection_name='bus', attribute_name='vehicle.moving')]
    ours = _compare(gts, preds, tokens)
    assert ours.mean_dist_aps['pedestrian'] == 0 and ours.label_tp_errors['bus']['trans_err'] == 1


def test_all_false_positives():
    gts, preds, tokens = random_scene(4)
    for p in preds:
        p['translation'] = p['translation'] + np.array([100.0, 0, 0])
    ours = _compare(gts, preds, tokens)
    assert ours.mean_ap == 0 and ours.nd_score == 0


def test_boxes_right_at_thresholds():
    """GT at integer coordinates, predictions offset by exactly 0.5/1/2/4 m (and just below)."""
    tokens = ['s0']
    gts, preds = [], []
    for i, off in enumerate([0.5, 1.0, 2.0, 4.0, np.nextafter(2.0, 0), np.nextafter(0.5, 0)]):
        g = dict(sample_token='s0', translation=np.array([10.0 * i, 0.0, 1.0]),
                 size=np.array([2.0, 4.0, 1.5]), yaw=0.3, velocity=np.array([1.0, 0.0]),
                 detection_name='car', attribute_name='vehicle.moving')
        gts.append(g)
        preds.append(dict(g, translation=g['translation'] + np.array([off, 0.0, 0.0]),
                          detection_score=0.9 - 0.1 * i))
    # two GT at the same distance from one prediction: the first GT must win
    for x in (100.0, 102.0):
        gts.append(dict(gts[0], translation=np.array([x, 0.0, 1.0])))
    preds.append(dict(preds[0], translation=np.array([101.0, 0.0, 1.0]), detection_score=0.95))
    ours = _compare(gts, preds, tokens)
    assert ours.label_aps['car'][0.5] < ours.label_aps['car'][4.0]


def test_protocol_matches_devkit_config():
    assert DetectionProtocol.from_devkit() == DetectionProtocol()


def test_dense_grid_with_distance_and_score_ties():
    """GT and predictions on a 0.5 m lattice: many exactly equal distances and scores."""
    rng = np.random.default_rng(21)
    tokens = ['g0', 'g1']
    gts, preds = [], []
    for tok in tokens:
        for _ in range(60):
            c = ('car', 'pedestrian', 'barrier')[rng.integers(3)]
            xy = rng.integers(-8, 8, 2) * 0.5
            gts.append(dict(sample_token=tok, translation=np.r_[xy, 1.0], size=np.array([1.0, 2.0, 1.5]),
                            yaw=0.0, velocity=np.zeros(2), detection_name=c,
                            attribute_name='' if c == 'barrier' else
                            {'car': 'vehicle.parked', 'pedestrian': 'pedestrian.moving'}[c]))
        for _ in range(90):
            g = gts[-rng.integers(1, 61)]
            preds.append(dict(g, translation=g['translation'] + np.r_[rng.integers(-4, 5, 2) * 0.5, 0],
                              detection_score=float(rng.integers(1, 5)) / 4))
    _compare(gts, preds, tokens)
