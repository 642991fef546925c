"""TemporalGRUMotionHead and its parts alone: where the observed past comes from (GTPast,
TrackedPast), which velocity the prior modes start from (ModePrior), the observation GRU, the
two winner-takes-all groups, and the features read along the track and where the agent is now."""
import pytest
import torch

from bevstack.models.heads.bev_sampling import sample_bev
from bevstack.models.temporal import GTPast, ModePrior, ObservedSteps, TemporalGRUMotionHead, TrackedPast

PC = (-40, -40, -1, 40, 40, 3)


def _head(**kw):
    args = dict(pc_range=PC, query_dims=8, bev_channels=8, hidden_dims=16, num_modes=3, fut_steps=4,
                past_steps=2, free_modes=1)
    return TemporalGRUMotionHead(**dict(args, **kw))


def _steps(a=2, s=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return ObservedSteps(torch.randn(a, s, 16, generator=g), torch.ones(a, s, dtype=torch.bool),
                         torch.randn(a, s, 2, generator=g))


def _zero_decoders(head):
    for dec in head.base.decoders:  # no learned displacement: only the prior is left
        torch.nn.init.zeros_(dec.weight)
        torch.nn.init.zeros_(dec.bias)


def test_the_gru_consumes_exactly_the_valid_observed_steps():
    torch.manual_seed(0)
    head = _head(past_steps=4, fut_steps=5, free_modes=2)
    y = torch.randn(3, 5, 16)
    mask = torch.tensor([[True] * 5, [False, False, True, True, True], [False] * 4 + [True]])
    track = ObservedSteps(y, mask, torch.zeros(3, 5, 2))
    here, vel = ObservedSteps(torch.randn(3, 5, 16), torch.ones(3, 5, dtype=torch.bool), torch.zeros(3, 5, 2)), torch.zeros(3, 2)
    trajs, logits = head(track, here, vel)
    assert trajs.shape == (3, 3, 5, 2) and logits.shape == (3, 3)
    y2 = y.clone()
    y2[~mask] = torch.randn(int((~mask).sum()), 16) * 5  # change only masked steps
    t2, l2 = head(track._replace(y=y2), here, vel)
    assert torch.allclose(t2, trajs) and torch.allclose(l2, logits)
    y3 = y.clone()
    y3[1, 2] += 1.0  # a valid observed step of agent 1
    t3, _ = head(track._replace(y=y3), here, vel)
    assert torch.allclose(t3[[0, 2]], trajs[[0, 2]]) and not torch.allclose(t3[1], trajs[1])
    with pytest.raises(ValueError, match='expected y'):
        head(track._replace(mask=mask[:, :4]), here, vel)


def test_prior_modes_extrapolate_the_velocity_and_the_free_modes_do_not():
    torch.manual_seed(0)
    head = _head()
    _zero_decoders(head)
    velocity = torch.tensor([[4.0, -2.0], [0.0, 1.0]])
    trajs, _ = head(_steps(), _steps(seed=1), velocity)
    t = torch.arange(1, 5, dtype=torch.float32) * 0.5
    expected = velocity[:, None, None] * t[None, None, :, None]  # (A, 1, T, 2)
    assert torch.allclose(trajs[:, :2], expected.expand(-1, 2, -1, -1), atol=1e-6)
    assert torch.equal(trajs[:, 2], torch.zeros(2, 4, 2))  # the free mode: no prior
    offsets = ModePrior(3, 1, 4, 0.5).offsets(velocity, torch.zeros(1))
    assert torch.allclose(offsets[:, :2], expected.expand(-1, 2, -1, -1)) and not offsets[:, 2].any()


def test_the_track_steers_the_prior_modes_and_the_spot_now_the_free_modes():
    torch.manual_seed(0)
    head = _head(free_modes=2)
    track, here = _steps(), _steps(seed=1)
    velocity = torch.tensor([[4.0, -2.0], [0.0, 1.0]])
    trajs, _ = head(track, here, velocity)
    other, _ = head(_steps(seed=2), here, velocity * 3)  # another track and velocity
    assert torch.allclose(other[:, 1:], trajs[:, 1:]) and not torch.allclose(other[:, 0], trajs[:, 0])
    moved_offsets, _ = head(track._replace(offsets=track.offsets + 1.0), here, velocity)  # offsets reach the GRU
    assert not torch.allclose(moved_offsets[:, 0], trajs[:, 0])
    y_here = here.y.clone()
    y_here[0, 0] += 5.0  # the history at agent 0's spot
    moved, _ = head(track, here._replace(y=y_here), velocity)
    assert torch.equal(moved[:, 0], trajs[:, 0]) and not torch.allclose(moved[0, 1:], trajs[0, 1:])
    assert torch.equal(moved[1], trajs[1])


def test_the_two_groups_train_as_their_own_winner_takes_all_terms():
    torch.manual_seed(0)
    head = _head(num_modes=4, free_modes=3)
    trajs = torch.randn(2, 4, 4, 2)
    gt, gmask = trajs[:, 0] + 0.1, torch.ones(2, 4)
    losses = head.grouped_wta_loss(trajs, torch.zeros(2, 4), gt, gmask)
    assert torch.isclose(losses['loss_reg'], torch.tensor(0.2), atol=1e-5)  # mode 0 is 0.1 m off per axis
    best_free = (trajs[:, 1:] - gt[:, None]).norm(dim=-1).mean(-1).argmin(1)
    l1 = (trajs[torch.arange(2), 1 + best_free] - gt).abs().sum(-1).mean()
    assert torch.isclose(losses['loss_reg_free'], l1, atol=1e-5)
    assert torch.equal(losses['loss_cls'], head.base.wta_loss(trajs, torch.zeros(2, 4), gt, gmask)['loss_cls'])
    for bad in (0, 4, -1):
        with pytest.raises(ValueError, match='free_modes'):
            _head(num_modes=4, free_modes=bad)
    with pytest.raises(TypeError, match="\\['free_past'\\] were options before"):
        _head(free_past='here')
    with pytest.raises(TypeError, match="unknown arguments \\['hiden_dims'\\]"):
        _head(hiden_dims=3)


def test_observed_steps_read_the_past_where_the_agent_was_and_where_it_is_now():
    """The track reads the *unwarped* history at the past position moved into that frame's ego frame;
    'here' reads each past frame at the current centre (no offsets)."""
    head = _head(query_dims=4, bev_channels=2, hidden_dims=8, num_modes=2, fut_steps=3)
    k, drive = 2, (20.0, 10.0)  # the ego drove +x: 20 m since frame 0, 10 m since frame 1
    prev2cur = torch.eye(4, dtype=torch.float64).repeat(1, k, 1, 1)
    prev2cur[0, :, 0, 3] = -torch.tensor(drive, dtype=torch.float64)  # a static point moves back in x
    past, center = torch.tensor([[[5.5, 3.5], [7.5, 3.5]]]), torch.tensor([[9.5, 3.5]])  # current ego frame
    hist = torch.zeros(1, k, 2, 80, 80)  # 1 m cells, row = x + 40, col = y + 40
    for s in range(k):
        hist[0, s, 0, int(past[0, s, 0] + drive[s] + 40), int(past[0, s, 1] + 40)] = s + 1.0
        hist[0, s, 1, int(center[0, 0] + drive[s] + 40), int(center[0, 1] + 40)] = 10.0 * (s + 1)
    temporal = dict(hist_raw=hist, hist_valid=torch.tensor([[True, False]]), prev2cur=prev2cur)
    track, here = head.observed_steps(torch.zeros(1, 2, 80, 80), temporal, [torch.zeros(1, 4)], [center], [past],
                                      [torch.ones(1, k, dtype=torch.bool)])
    assert track.y.shape == (1, k + 1, 6) and track.mask.tolist() == [[True, False, True]]  # frame 1 missing
    assert torch.allclose(track.y[0, :k, 4], torch.tensor([1.0, 2.0]))  # each frame's own spike
    assert torch.allclose(track.offsets[0], torch.tensor([[-4.0, 0.0], [-2.0, 0.0], [0.0, 0.0]]))
    assert torch.allclose(here.y[0, :k, 5], torch.tensor([10.0, 20.0])) and not here.offsets.any()
    assert torch.equal(here.y[:, k], track.y[:, k]) and here.mask.tolist() == track.mask.tolist()
    bev = torch.randn(1, 2, 80, 80)
    track, _ = head.observed_steps(bev, temporal, [torch.zeros(1, 4)], [center], [past], [torch.ones(1, k, dtype=torch.bool)])
    assert torch.allclose(track.y[0, k, 4:], sample_bev(bev, center[None], (-40, -40, 40, 40))[0, 0])  # now: the fused BEV


def test_gt_past_jitters_and_thins_the_matched_gt_past():
    centers = [torch.zeros(3000, 2)]
    gt_past = torch.tensor([[-9.0, 0.0], [-2.0, 0.0], [-1.0, 0.0]]).expand(3000, -1, -1)  # 3 steps, 2 read
    batch = dict(gt_past=[gt_past], gt_past_mask=[torch.ones(3000, 3, dtype=torch.bool)])
    assign = [(None, torch.arange(3000))]
    past, mask = GTPast(2, 0.0, 0.0)(centers, batch, assign)
    assert torch.equal(past[0], gt_past[:, 1:]) and mask[0].all()
    torch.manual_seed(0)
    past, mask = GTPast(2, 0.3, 0.25)(centers, batch, assign)
    assert abs((past[0] - gt_past[:, 1:]).std().item() - 0.3) < 0.02 and abs(mask[0].float().mean().item() - 0.75) < 0.03
    with pytest.raises(ValueError, match='past_drop'):
        GTPast(2, 0.3, 2.0)
    with pytest.raises(ValueError, match='past_noise'):
        _head(past_noise=-1.0)
    with pytest.raises(KeyError, match='gt_past'):
        GTPast(2, 0.3, 0.1)(centers, {}, assign)


def test_tracked_past_uses_the_track_and_backtracks_the_untracked():
    boxes = torch.zeros(2, 9)
    boxes[:, 7:9] = torch.tensor([2.0, 0.0])
    track = torch.tensor([[[-3.0, 1.0], [-1.0, 0.5]], [[9.0, 9.0], [9.0, 9.0]]])
    mask = torch.tensor([[True, False], [False, False]])
    tracked = TrackedPast(2, 0.5)
    past, pmask = tracked([boxes], {'det.track_past': [track], 'det.track_past_mask': [mask]})
    assert torch.equal(past[0][0], track[0]) and pmask[0][0].tolist() == [True, False]
    assert torch.allclose(past[0][1], torch.tensor([[-2.0, 0.0], [-1.0, 0.0]])) and pmask[0][1].all()
    past, pmask = tracked([boxes], {})  # no tracker: the backtrack
    assert torch.allclose(past[0][0], past[0][1]) and pmask[0].all()
    # a tracker with more slots gives its newest ones, with fewer the oldest steps are masked
    long_track = torch.cat([torch.full((2, 1, 2), 5.0), track], 1)
    past, pmask = tracked([boxes], {'det.track_past': [long_track], 'det.track_past_mask': [torch.cat([mask[:, :1], mask], 1)]})
    assert torch.equal(past[0][0], track[0]) and pmask[0][0].tolist() == [True, False]
    past, pmask = tracked([boxes], {'det.track_past': [track[:, 1:]], 'det.track_past_mask': [~mask[:, 1:]]})
    assert torch.equal(past[0][0, 1], track[0, 1]) and pmask[0][0].tolist() == [False, True]
    with pytest.raises(ValueError, match='det.track_past'):
        tracked([boxes], {'det.track_past': [track[0]], 'det.track_past_mask': [mask]})


def test_the_prior_velocity_is_the_gt_in_training_and_the_runner_up_for_a_box_held_still():
    boxes = torch.zeros(3, 9)
    boxes[:, 7:9] = 1.0
    gt = torch.zeros(4, 9)
    gt[:, 7:9] = torch.tensor([[2.0, 2.0], [3.0, 3.0], [float('nan'), float('nan')], [5.0, 5.0]])
    out = ModePrior.train_velocity(boxes, dict(gt_boxes=[gt]), 0, torch.tensor([3, 0, 2]))
    assert torch.equal(out[:, 7:9], torch.tensor([[5.0, 5.0], [2.0, 2.0], [1.0, 1.0]]))  # NaN GT: predicted
    assert torch.all(boxes[:, 7:9] == 1.0) and ModePrior.train_velocity(boxes, {}, 0, None) is boxes
    boxes = [torch.zeros(3, 9), torch.zeros(1, 9)]
    boxes[0][0, 7:9] = torch.tensor([1.0, 2.0])  # moving: keeps its velocity
    alts = [torch.tensor([[[5.0, 0.0], [7.0, 7.0]], [[0.0, -3.0], [9.0, 9.0]], [[4.0, 4.0], [3.0, 3.0]]]),
            torch.tensor([[[8.0, 0.0], [2.0, 2.0]]])]
    masks = [torch.tensor([[True, True], [True, False], [False, True]]), torch.tensor([[True, True]])]
    vel = ModePrior.test_velocity(boxes, {'det.velocity_alternatives': alts, 'det.velocity_alternatives_mask': masks})
    # moving / held still with a runner-up / held still, its first runner-up masked / the next sample
    assert vel.tolist() == [[1.0, 2.0], [0.0, -3.0], [0.0, 0.0], [8.0, 0.0]]
    assert torch.equal(ModePrior.test_velocity(boxes, {}), torch.cat(boxes)[:, 7:9])  # no tracker: the box's
    with pytest.raises(ValueError, match='det.velocity_alternatives'):
        ModePrior.test_velocity(boxes, {'det.velocity_alternatives': [a[:, 0] for a in alts],
                                        'det.velocity_alternatives_mask': masks})


def test_predict_reads_the_tracker_context_and_a_frame_without_boxes_gets_empty_forecasts():
    torch.manual_seed(0)
    head = TemporalGRUMotionHead(pc_range=(-51.2, -51.2, -1.0, 51.2, 51.2, 3.0), query_dims=8, bev_channels=8,
                                 hidden_dims=16).eval()
    temporal = dict(hist_raw=torch.randn(1, 4, 8, 20, 20), hist_valid=torch.ones(1, 4, dtype=torch.bool),
                    prev2cur=torch.eye(4, dtype=torch.float64).repeat(1, 4, 1, 1))
    boxes = torch.zeros(1, 10, 9)
    ctx = {'det.queries': torch.randn(1, 10, 8), 'det.boxes': boxes, 'det.keep': [torch.tensor([2, 5])]}
    bev = torch.randn(1, 8, 20, 20)
    plain = head.predict(bev, dict(temporal=temporal), ctx)[0]
    assert plain['trajs'].shape == (2, 6, 12, 2) and torch.allclose(plain['traj_scores'].sum(-1), torch.ones(2))
    alt = dict(ctx, **{'det.velocity_alternatives': [torch.tensor([[[6.0, 0.0]], [[0.0, 0.0]]])],
                       'det.velocity_alternatives_mask': [torch.tensor([[True], [False]])]})
    runner_up = head.predict(bev, dict(temporal=temporal), alt)[0]
    t = torch.arange(1, 13, dtype=torch.float32) * 0.5
    assert torch.allclose(runner_up['trajs'][0, :3, :, 0] - plain['trajs'][0, :3, :, 0], 6.0 * t.expand(3, -1), atol=1e-4)
    assert torch.equal(runner_up['trajs'][1], plain['trajs'][1]) and torch.equal(runner_up['trajs'][0, 3:], plain['trajs'][0, 3:])
    empty = head.predict(bev, dict(temporal=temporal), dict(ctx, **{'det.keep': [torch.zeros(0, dtype=torch.long)]}))
    assert empty[0]['trajs'].shape == (0, 6, 12, 2) and empty[0]['traj_scores'].shape == (0, 6)
    with pytest.raises(KeyError, match='det.keep'):
        head.predict(bev, dict(temporal=temporal), {'det.queries': ctx['det.queries'], 'det.boxes': boxes})
    with pytest.raises(KeyError, match="batch\\['temporal'\\]"):
        head.predict(bev, {}, ctx)
