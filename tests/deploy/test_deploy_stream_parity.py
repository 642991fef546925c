"""The streaming parity's tracker rows: HistoryVelocity's runner-up pick is discontinuous at a near tie (a
1e-5 m change, another runtime's float noise, swaps an 8.5 m/s prior: a held-still box's prior modes move
tens of metres over 6 s), and ``decision_flips`` marks exactly such rows, not the float noise of one pick."""
import numpy as np
import pytest
import torch

from bevstack.constants import DETECTION_CLASSES
from bevstack.deploy.stream_parity import TrackerRecorder, any_flip, decision_flips
from bevstack.models.temporal import HistoryVelocity

CAR = DETECTION_CLASSES.index('car')
LINE_A, LINE_B = np.array([6.0, 0.0]), np.array([0.0, 6.0])  # m/s: two lines of cars, each in 2 past frames


def _frame(t: int, nudge_a: float, nudge_b: float, b_first: bool = False, newest: bool = False):
    """t = 0..4, 0.5 s apart, the current frame t = 4: a car at the origin now and in every past frame
    (standing still wins); in the 2 newest past frames one car on each line, the older one moved
    sideways by ``nudge`` m (the newest one with ``newest``; the lines tie but for the nudges)."""
    xy = [(0.0, 0.0)]
    if 2 <= t < 4:
        ago = 0.5 * (4 - t)
        side = (ago > 0.5) != newest
        a = (-LINE_A[0] * ago, -LINE_A[1] * ago + nudge_a * side)
        b = (-LINE_B[0] * ago + nudge_b * side, -LINE_B[1] * ago)
        xy += [b, a] if b_first else [a, b]  # the detector's top-k order of the two
    boxes = torch.zeros(len(xy), 9)
    boxes[:, :2] = torch.tensor(xy)
    meta = dict(sample_token=f's-{t}', scene_token='s', timestamp=10 ** 9 + 500_000 * t, ego2global=np.eye(4).tolist())
    return [dict(boxes=boxes, scores=torch.full((len(xy),), 0.8), labels=torch.full((len(xy),), CAR))], [meta]


def _stream(nudge_a: float, nudge_b: float, b_first: bool = False, newest: bool = False):
    """The current frame's tracker results, recorded as the streaming parity does."""
    tracker = HistoryVelocity(alternatives=1)
    recorder = TrackerRecorder(tracker)
    for t in range(5):
        tracker(*_frame(t, nudge_a, nudge_b, b_first, newest))
        results = recorder.take()
    recorder.close()
    return results


def test_a_near_tie_of_runner_ups_flips_with_float_noise():
    a_wins, b_wins = _stream(0.0, 1e-5), _stream(1e-5, 0.0)  # inputs 1e-5 m apart
    for res in (a_wins, b_wins):
        assert torch.all(res[0]['boxes'][0, 7:9] == 0)  # held still on both sides: the same box output
    alt_a, alt_b = a_wins[0]['velocity_alternatives'][0, 0], b_wins[0]['velocity_alternatives'][0, 0]
    assert torch.allclose(alt_a, torch.tensor(LINE_A, dtype=torch.float32), atol=1e-3)
    assert torch.allclose(alt_b, torch.tensor(LINE_B, dtype=torch.float32), atol=1e-3)
    # the prior modes extrapolate the runner-up of a held-still box: 6 s apart by |A - B| * 6 = 51 m
    assert float((alt_a - alt_b).norm()) * 6.0 > 50.0


def test_the_residual_decides_not_the_row_order():
    """Line A's newest car 2e-5 m off (its hypotheses' residuals 2e-5 and 4e-5 m, line B's 0): below
    float32's 1.2e-4 resolution of 2000 - 5.0, where the ranks of these 2-frame hypotheses sit, so packed in
    float32 they tied and the lower row won (A when the detector ranked A first). Line B wins either way."""
    for b_first in (False, True):
        alt = _stream(2e-5, 0.0, b_first, newest=True)[0]['velocity_alternatives'][0, 0]
        assert torch.allclose(alt, torch.tensor(LINE_B, dtype=torch.float32), atol=1e-3), b_first


def test_decision_flips_marks_the_other_pick_not_the_noise():
    def flips(*args):
        return any_flip(decision_flips(*args))

    a_wins, b_wins = _stream(0.0, 1e-5), _stream(1e-5, 0.0)
    valid, perm = torch.ones(1, 1, dtype=torch.bool), torch.zeros(1, 1, dtype=torch.long)
    fields = decision_flips(a_wins, b_wins, valid, valid, perm)
    assert [n for n, m in fields.items() if m.any()] == ['velocity_alternatives']  # the runner-up, not the winner
    assert flips(a_wins, b_wins, valid, valid, perm).tolist() == [[True]]
    noisy = [{k: v + 2e-5 if v.is_floating_point() else v for k, v in a_wins[0].items()}]  # the same pick
    assert flips(a_wins, noisy, valid, valid, perm).tolist() == [[False]]
    # rows are matched through perm and only valid rows count
    two = torch.tensor([[True, True]])
    pair = [{k: torch.cat([v, v]) for k, v in a_wins[0].items()}]
    other = [{k: torch.cat([v, w]) for (k, v), w in zip(a_wins[0].items(), b_wins[0].values())}]
    assert flips(pair, other, two, two, torch.tensor([[0, 1]])).tolist() == [[False, True]]
    assert flips(pair, other, two, two, torch.tensor([[1, 0]])).tolist() == [[True, False]]
    one = torch.tensor([[True, False]])  # the eager side kept one box (its tracker saw one row)
    assert flips(a_wins, other, one, two, torch.tensor([[0, 1]])).tolist() == [[False, False]]
    assert flips(a_wins, other, one, two, torch.tensor([[1, 0]])).tolist() == [[True, False]]


def test_flip_report_names_the_frame_row_and_the_output_that_differs():
    from bevstack.deploy.bench import flip_report
    eager = dict(boxes=torch.zeros(1, 3, 9), trajs=torch.zeros(1, 3, 6, 12, 2))
    got = dict(boxes=eager['boxes'].clone(), trajs=eager['trajs'].clone())
    got['boxes'][0, 2, 0], got['trajs'][0, 2, 1, 5, 0] = 1e-5, 45.0
    fields = dict(velocity=torch.tensor([[False, False, False]]), velocity_alternatives=torch.tensor([[False, False, True]]))
    (entry,) = flip_report(7, fields, any_flip(fields), eager, got)
    assert (entry['frame'], entry['sample'], entry['row'], entry['differs']) == (7, 0, 2, ['velocity_alternatives'])
    assert entry['boxes_max_abs'] == pytest.approx(1e-5) and entry['trajs_max_abs'] == 45.0
