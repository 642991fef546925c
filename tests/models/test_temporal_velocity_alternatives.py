"""HistoryVelocity(alternatives=n): the tracker's runner-up velocities, and the motion head's prior
modes extrapolating them (alternative_priors)."""
import numpy as np
import pytest
import torch

from bevstack.constants import DETECTION_CLASSES
from bevstack.models.heads.temporal_gru_motion_head import TemporalGRUMotionHead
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
    plain, out = _last(HistoryVelocity()), _last(HistoryVelocity(alternatives=3))
    assert torch.equal(out['boxes'], plain['boxes']) and torch.allclose(out['boxes'][0, 7:9], torch.zeros(2))
    assert 'velocity_alternatives' not in plain  # off by default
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


def _head(**kw):
    return TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=8, bev_channels=8, hidden_dims=16,
                                 num_modes=4, fut_steps=3, past_steps=2, velocity_prior=True, free_modes=1, **kw)


def test_an_agent_held_still_extrapolates_the_first_runner_up_on_its_prior_modes():
    torch.manual_seed(0)
    head = _head(alternative_priors=True).eval()
    boxes = [torch.zeros(3, 9), torch.zeros(1, 9)]
    boxes[0][0, 7:9] = torch.tensor([1.0, 2.0])  # moving: keeps its velocity
    alts = [torch.tensor([[[5.0, 0.0], [7.0, 7.0]], [[0.0, -3.0], [9.0, 9.0]], [[4.0, 4.0], [3.0, 3.0]]]),
            torch.tensor([[[8.0, 0.0], [2.0, 2.0]]])]
    masks = [torch.tensor([[True, True], [True, False], [False, True]]), torch.tensor([[True, True]])]
    ctx = {'det.velocity_alternatives': alts, 'det.velocity_alternatives_mask': masks}
    vel = head._prior_velocity(boxes, ctx)
    # moving / held still with a runner-up / held still, its first runner-up masked / the next sample
    assert vel.tolist() == [[1.0, 2.0], [0.0, -3.0], [0.0, 0.0], [8.0, 0.0]]
    assert torch.equal(head._prior_velocity(boxes, {}), torch.cat(boxes)[:, 7:9])  # no tracker: the box's
    # the prior modes move by that velocity's extrapolation, the free mode not at all
    y, mask = torch.randn(4, 3, 16), torch.ones(4, 3, dtype=torch.bool)
    still, _ = head(y, mask, torch.zeros(4, 3, 2), torch.cat(boxes)[:, 7:9])
    moved, _ = head(y, mask, torch.zeros(4, 3, 2), vel)
    t = torch.tensor([0.5, 1.0, 1.5])[None, :, None]
    shift = (vel - torch.cat(boxes)[:, 7:9])[:, None, None] * t[None]  # (A, 1, T, 2)
    assert torch.allclose(moved[:, :3] - still[:, :3], shift.expand(-1, 3, -1, -1), atol=1e-5)
    assert torch.equal(moved[:, 3], still[:, 3])
    with pytest.raises(ValueError, match='det.velocity_alternatives'):
        head._prior_velocity(boxes, {'det.velocity_alternatives': [a[:, 0] for a in alts],
                                     'det.velocity_alternatives_mask': masks})
    with pytest.raises(ValueError, match='alternative_priors'):
        TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), num_modes=2, velocity_prior=True,
                              alternative_priors=True)
