"""The cases of the devkit's nuscenes/eval/prediction/tests/test_metrics.py run through bevstack's
per-agent motion functions: equal to the devkit's functions and to that test's expected values.

The devkit test's arrays are per agent ``[num_modes, T, 2]`` (or batched ``[B, num_modes, T, 2]``)
with the ground truth stacked per mode; bevstack takes ``trajs (N, M, T, 2)``, ``gt (N, T, 2)``.
Its serialisation/aggregator cases (returns_2d_array, RowMean, serialize, deserialize_metric,
flatten_metrics) exercise devkit plumbing bevstack does not have; its OffRoadRate cases need the
real nuScenes maps and are replaced by test_eval_off_road.py on a map the devkit reads.
"""
import numpy as np
import pytest
from nuscenes.eval.prediction import metrics as dk

from bevstack.evaluation.motion import min_ade_k, min_fde_k, miss_top_k

X1 = np.ones((1, 5, 2))
Y1 = np.expand_dims(np.arange(10).reshape(5, 2), 0)
P1 = np.array([[1.]])
XM = np.repeat(X1, 3, axis=0)
XM[0], XM[2] = 0, 2
YM = np.repeat(Y1, 3, axis=0)
PM = np.array([[0.2, 0.5, 0.3]])
XB = np.repeat(np.expand_dims(XM, 0), 5, axis=0)
YB = np.repeat(np.expand_dims(YM, 0), 5, axis=0)
PB = np.array([[0.2, 0.5, 0.3], [0.5, 0.3, 0.2], [0.2, 0.3, 0.5], [0.3, 0.2, 0.5], [0.3, 0.5, 0.2]])

CASES = {'one_mode': (X1, Y1, P1), 'many_modes': (XM, YM, PM), 'many_batches_and_modes': (XB, YB, PB)}


def _ours(x, y, p):
    """Devkit layout -> (trajs (N, M, T, 2), gt (N, T, 2), probs (N, M))."""
    if x.ndim == 3:
        x, y = x[None], y[None]
    return x.astype(float), y[:, 0].astype(float), p


def _per_mode(fn, x, y, p, **kw):
    """(N, M) value of each mode alone (k = 1 over a one-mode slice)."""
    trajs, gt, _ = _ours(x, y, p)
    return np.stack([fn(trajs[:, j:j + 1], gt, np.ones((len(gt), 1)), 1, **kw)
                     for j in range(trajs.shape[1])], axis=1)


def _top_k(fn, x, y, p, **kw):
    """(N, M) columns k = 1..M, the devkit's layout of min_ade_k / min_fde_k / miss_rate_top_k."""
    trajs, gt, probs = _ours(x, y, p)
    return np.stack([fn(trajs, gt, probs, k, **kw) for k in range(1, trajs.shape[1] + 1)], axis=1)


MEAN = {'one_mode': [[5.33529]], 'many_modes': [[6.45396, 5.33529, 4.49286]],
        'many_batches_and_modes': 5 * [[6.45396, 5.33529, 4.49286]]}
MAX = {'one_mode': [[10.63014]], 'many_modes': [[12.04159, 10.63014, 9.21954]],
       'many_batches_and_modes': 5 * [[12.04159, 10.63014, 9.21954]]}


@pytest.mark.parametrize('case', list(CASES))
def test_mean_distances(case):
    value = _per_mode(min_ade_k, *CASES[case])
    np.testing.assert_allclose(value, MEAN[case], atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(value, dk.mean_distances(CASES[case][0], CASES[case][1]).reshape(value.shape),
                               rtol=1e-12)


@pytest.mark.parametrize('case', list(CASES))
def test_final_distances(case):
    """The devkit's test_final_distances_* check max_distances (equal here: errors grow)."""
    x, y, p = CASES[case]
    value = _per_mode(min_fde_k, x, y, p)
    np.testing.assert_allclose(value, MAX[case], atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(value, dk.max_distances(x, y).reshape(value.shape), rtol=1e-12)


@pytest.mark.parametrize('case', list(CASES))
def test_max_distances_through_the_miss_rule(case):
    """max_distances: a mode misses at tolerance d exactly when its max error >= d."""
    x, y, p = CASES[case]
    d = np.asarray(dk.max_distances(x, y), float)
    d = d.reshape(-1, x.shape[-3])
    np.testing.assert_allclose(d, MAX[case], atol=1e-4, rtol=1e-4)
    for j in range(d.shape[1]):
        at = _per_mode(miss_top_k, x, y, p, tolerance=d[0, j])[:, j]
        above = _per_mode(miss_top_k, x, y, p, tolerance=np.nextafter(d[0, j], np.inf))[:, j]
        assert at.all() and not above.any()


@pytest.mark.parametrize('case,tol,expected', [
    ('one_mode', 1, [[True]]), ('one_mode', 15, [[False]]), ('many_modes', 10, [[True, True, False]]),
    ('many_batches_and_modes', 10, 5 * [[True, True, False]])])
def test_miss_max_distances(case, tol, expected):
    x, y, p = CASES[case]
    value = _per_mode(miss_top_k, x, y, p, tolerance=tol)
    np.testing.assert_array_equal(value, expected)
    np.testing.assert_array_equal(value, dk.miss_max_distances(x, y, tol).reshape(value.shape))


MISS_TOP_K = {'one_mode': (2, [[True]]), 'many_modes': (10, [[True, False, False]]),
              'many_batches_and_modes': (10, [[True, False, False], [True, True, False],
                                              [False, False, False], [False, False, False],
                                              [True, True, False]])}


@pytest.mark.parametrize('case', list(CASES))
def test_miss_rate_top_k(case):
    x, y, p = CASES[case]
    tol, expected = MISS_TOP_K[case]
    value = _top_k(miss_top_k, x, y, p, tolerance=tol)
    np.testing.assert_array_equal(value, expected)
    np.testing.assert_array_equal(value, dk.miss_rate_top_k(x, y, p, tol))


MIN_ADE = {'one_mode': [[5.33529]], 'many_modes': [[5.33529, 4.49286, 4.49286]],
           'many_batches_and_modes': [[5.33529, 4.49286, 4.49286], [6.45396, 5.33529, 4.49286],
                                      [4.49286, 4.49286, 4.49286], [4.49286, 4.49286, 4.49286],
                                      [5.33529, 5.33529, 4.49286]]}
MIN_FDE = {'one_mode': [[10.63014]], 'many_modes': [[10.63014, 9.21954, 9.21954]],
           'many_batches_and_modes': [[10.63014, 9.21954, 9.21954], [12.04159, 10.63014, 9.21954],
                                      [9.21954, 9.21954, 9.21954], [9.21954, 9.21954, 9.21954],
                                      [10.63014, 10.64014, 9.21954]]}  # sic (the devkit's 1e-3 tolerance)


@pytest.mark.parametrize('case', list(CASES))
@pytest.mark.parametrize('ours_fn,devkit_fn,expected,tol', [
    (min_ade_k, dk.min_ade_k, MIN_ADE, 1e-4), (min_fde_k, dk.min_fde_k, MIN_FDE, 1e-3)],
    ids=['min_ade_k', 'min_fde_k'])
def test_min_ade_fde_k(case, ours_fn, devkit_fn, expected, tol):
    x, y, p = CASES[case]
    value = _top_k(ours_fn, x, y, p)
    np.testing.assert_allclose(value, expected[case], atol=tol, rtol=tol)  # the devkit test's
    np.testing.assert_allclose(value, devkit_fn(x, y, p), rtol=1e-12)


def test_stack_ground_truth_is_broadcasting():
    """stack_ground_truth copies the GT per mode; bevstack broadcasts (N, T, 2) against modes."""
    gt = np.arange(10.).reshape(5, 2)
    stacked = dk.stack_ground_truth(gt, 10)
    assert stacked.shape == (10, 5, 2)
    trajs = np.random.default_rng(0).normal(size=(1, 10, 5, 2))
    probs = np.linspace(0.1, 1, 10)[None]
    np.testing.assert_allclose(min_ade_k(trajs, gt[None], probs, 10),
                               dk.min_ade_k(trajs[0], stacked, probs)[0, -1], rtol=1e-12)


@pytest.mark.parametrize('n_modes,expected_cols', [(1, [0, 0, 0, 0]), (25, [0, 4, 14, 24]),
                                                   (15, [0, 4, 14, 14])])
def test_desired_number_of_modes_is_k_clamping(n_modes, expected_cols):
    """desired_number_of_modes takes column min(k, M) - 1 for k in (1, 5, 15, 25); bevstack
    clamps k to M the same way."""
    rng = np.random.default_rng(n_modes)
    trajs = rng.normal(size=(3, n_modes, 4, 2))
    gt, probs = rng.normal(size=(3, 4, 2)), rng.random((3, n_modes))
    full = _top_k(min_ade_k, trajs, np.repeat(gt[:, None], n_modes, 1), probs)
    picked = dk.desired_number_of_modes(full, [1, 5, 15, 25])
    np.testing.assert_array_equal(picked, full[:, expected_cols])
    for col, k in zip(expected_cols, (1, 5, 15, 25)):
        np.testing.assert_array_equal(min_ade_k(trajs, gt, probs, k), full[:, col])
