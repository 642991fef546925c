"""HistoryVelocity(alternatives=n): the tracker's runner-up velocities (the motion head's prior modes
extrapolate the first for a box held still: test_temporal_motion_head.py)."""
import numpy as np
import pytest
import torch

from bevstack.constants import DETECTION_CLASSES
from bevstack.models.temporal import HistoryVelocity

CAR = DETECTION_CLASSES.index('car')
STRONG, WEAK = np.array([6.0, 0.0]), np.array([0.0, 6.0])  # m/s: lines seen in 4 and in 2 past frames


def _frame(t):
    """t = 0..4, 0.5 s apart, the current frame is t = 4: one car at the origin now; before, a car at
    the origin in every frame (standing still wins), a line of cars ending there at STRONG (4 frames)
    and one at WEAK (the 2 newest past frames)."""
    xy = [(0.0, 0.0)]
    if t < 4:
        ago = 0.5 * (4 - t)
        xy.append(tuple(-STRONG * ago))
        if t >= 2:
            xy.append(tuple(-WEAK * ago))
    boxes = torch.zeros(len(xy), 9)
    boxes[:, :2] = torch.tensor(xy)
    boxes[:, 7:9] = 9.9
    meta = dict(sample_token=f's-{t}', scene_token='s', timestamp=10 ** 9 + 500_000 * t, ego2global=np.eye(4).tolist())
    return dict(boxes=boxes, scores=torch.full((len(xy),), 0.8), labels=torch.full((len(xy),), CAR)), meta


def _last(hv):
    return [hv(*map(lambda x: [x], _frame(t)))[0] for t in range(5)][-1]


def test_the_runner_up_hypotheses_come_best_supported_first_and_distinct():
    plain, out = _last(HistoryVelocity(alternatives=0)), _last(HistoryVelocity(alternatives=3))
    assert torch.equal(out['boxes'], plain['boxes']) and torch.allclose(out['boxes'][0, 7:9], torch.zeros(2))
    assert 'velocity_alternatives' not in plain and _last(HistoryVelocity())['velocity_alternatives'].shape == (1, 1, 2)
    alt, ok = out['velocity_alternatives'][0], out['velocity_alternatives_mask'][0]  # (3, 2), (3,)
    assert ok.tolist() == [True, True, False]  # the duplicates of the lines and of standing still are vetoed
    assert torch.allclose(alt[0], torch.tensor(STRONG, dtype=torch.float32), atol=1e-4)
    assert torch.allclose(alt[1], torch.tensor(WEAK, dtype=torch.float32), atol=1e-4)
    assert torch.all(alt[2] == 0)
    # a gap wider than the lines' speed leaves nothing distinct from standing still
    wide = _last(HistoryVelocity(alternatives=2, alternative_gap=7.0))
    assert not wide['velocity_alternatives_mask'].any()
    with pytest.raises(ValueError, match='alternatives'):
        HistoryVelocity(alternatives=-1)
    with pytest.raises(ValueError, match='alternative_gap'):
        HistoryVelocity(alternatives=1, alternative_gap=0.0)
