"""Temporal detector: streaming = recompute from scratch, new scene clears the cache, training on
clips, the GRU over observed steps (mask), single-frame checkpoint loading, configs."""
import copy

import numpy as np
import pytest
import torch

import bevstack.models  # noqa: F401
import bevstack.models.temporal  # noqa: F401
import test_heads_detector as hd  # the heads area's config/shrink/batch helpers
from bevstack import geometry
from bevstack.models.heads.bev_sampling import sample_bev
from bevstack.models.heads.temporal_gru_motion_head import TemporalGRUMotionHead
from bevstack.models.temporal.checkpoint import load_single_frame_weights
from bevstack.engine.data import SceneShardSampler
from bevstack.models.temporal.streaming import is_streaming_model, reset_streaming
from bevstack.registry import DETECTORS

TINY = 'configs/quantify/quantify_r18_synthetic_tiny.py'
TINY_T = 'configs/quantify/quantify_r18_synthetic_tiny_temporal.py'
K = 2  # history frames in these tests


def _shrink_temporal(cfg, fusion='TemporalSelfAttention'):
    cfg = copy.deepcopy(cfg)
    enc = cfg['bev_encoder']
    spatial = hd.shrink(dict(cfg, bev_encoder=enc['spatial']))
    cfg.update({k: v for k, v in spatial.items() if k != 'bev_encoder'})
    enc.update(spatial=spatial['bev_encoder'], num_history=K,
               fusion=dict(enc['fusion'], type=fusion) if fusion == 'TemporalSelfAttention' else dict(type=fusion))
    cfg['heads']['motion']['past_steps'] = K
    return _fp32(cfg)


def _fp32(cfg):
    """fp32 throughout: streaming = recompute is a float32 tolerance, and on a CPU with native bf16
    the config's bf16 convs would round the ~1e-6 batch-composition differences up to ~1e-3."""
    cfg['img_precision'] = None
    if 'conv_precision' in cfg['heads']['det']:
        cfg['heads']['det']['conv_precision'] = None
    return cfg


def build(fusion='TemporalSelfAttention', seed=0):
    torch.manual_seed(seed)
    model = DETECTORS.build(_shrink_temporal(hd.model_section(TINY_T)['model'], fusion))
    fresh = list(model.bev_encoder.fusion.parameters())
    fresh += list(model.bev_encoder.motion.parameters()) if model.bev_encoder.motion is not None else []
    for p in fresh:  # let the history matter (a fresh fusion or motion cue = identity)
        torch.nn.init.normal_(p, std=0.2)
    return model.eval()


def _frame(t, scene='scA', seed=0):
    """One frame of a scene driving forward and turning: (B=1) batch with metas."""
    batch = hd.tiny_batch(b=1)
    g = torch.Generator().manual_seed(1000 * seed + t)
    batch['img'] = torch.randn(batch['img'].shape, generator=g)
    pose = geometry.make_transform([3.0 * t, 0.5 * t, 0.0], geometry.yaw_to_quat(0.1 * t))
    batch['metas'] = [dict(sample_token=f'{scene}-{t}', scene_token=scene, timestamp=10 ** 9 + 500_000 * t,
                           frame_idx=t, ego2global=pose.tolist(), bev_aug=np.eye(4).tolist(), img_shape=(32, 64))]
    return batch


def _clip(frames, t):
    """Frame t with its history (the previous K frames) as a ClipDataset batch would carry it."""
    batch = dict(frames[t])
    hist = [frames[j] if j >= 0 else None for j in range(t - K, t)]
    ref = frames[t]
    batch['hist_img'] = torch.stack([h['img'][0] if h else torch.zeros_like(ref['img'][0]) for h in hist])[None]
    batch['hist_ego2img'] = torch.stack([h['ego2img'][0] if h else ref['ego2img'][0] for h in hist])[None]
    batch['hist_ego2global'] = torch.stack([torch.tensor(h['metas'][0]['ego2global'] if h else np.eye(4))
                                            for h in hist]).double()[None]
    batch['hist_bev_aug'] = torch.eye(4, dtype=torch.float64).repeat(1, K, 1, 1)
    batch['hist_valid'] = torch.tensor([[h is not None for h in hist]])
    return batch


def test_streaming_equals_recompute_and_a_new_scene_clears_the_cache():
    model = build()
    assert is_streaming_model(model)
    frames = [_frame(t) for t in range(4)]
    with torch.no_grad():
        streamed = [model.extract_bev(dict(f)) for f in frames]
        recomputed = [model.extract_bev(_clip(frames, t)) for t in range(4)]
        for s, r in zip(streamed, recomputed):
            assert torch.allclose(s, r, atol=1e-5)
        alone = model.extract_bev(_clip([frames[3]], 0))  # frame 3 without history
        assert not torch.allclose(streamed[3], alone, atol=1e-3)  # the history is really used
        other = _frame(0, scene='scB', seed=1)
        assert torch.allclose(model.extract_bev(dict(other)), model.extract_bev(_clip([other], 0)), atol=1e-5)
        reset_streaming(model)  # frames of one scene may also share a batch (taken in order)
        model.extract_bev(dict(frames[0]))
        pair = dict(frames[1], img=torch.cat([frames[1]['img'], frames[2]['img']]),
                    ego2img=torch.cat([frames[1]['ego2img'], frames[2]['ego2img']]),
                    metas=frames[1]['metas'] + frames[2]['metas'])
        assert torch.allclose(model.extract_bev(pair), torch.cat(recomputed[1:3]), atol=1e-5)
        assert model.history_velocity is not None  # the config's tracker: it acts only when streaming
        tracker, outputs = model.history_velocity, {}
        for name, hv in (('off', None), ('on', tracker)):
            model.history_velocity = hv
            clip = model.predict(_clip(frames, 3))
            reset_streaming(model)
            for f in frames:
                streamed = model.predict(dict(f))
            outputs[name] = clip[0], streamed[0]
    clip, streamed = outputs['off']
    for key in ('boxes', 'scores', 'map_probs', 'trajs'):
        assert torch.allclose(clip[key], streamed[key], atol=1e-4), key
    clip, streamed = outputs['on']  # with the tracker only the velocities (and so the forecasts) may differ
    assert torch.allclose(clip['boxes'][:, :7], streamed['boxes'][:, :7], atol=1e-4)
    for key in ('scores', 'map_probs'):
        assert torch.allclose(clip[key], streamed[key], atol=1e-4), key


def test_streaming_after_a_time_gap_holds_zeros_like_a_clip_without_history():
    """Frames older than history_seconds leave the window: the cached history reads zeros there
    (not the stale frames) and the output is the one without history."""
    model = build()
    frames = [_frame(t) for t in range(3)]
    gap = copy.deepcopy(frames[2])
    gap['metas'][0]['timestamp'] += 2_000_000  # 2 s later: frames 0 and 1 are 2.5 and 3 s old
    with torch.no_grad():
        for f in frames[:2]:
            model.extract_bev(dict(f))
        batch = dict(gap)
        fused = model.extract_bev(batch)
        assert not batch['temporal']['hist_valid'].any()
        assert torch.count_nonzero(batch['temporal']['hist_raw']) == 0
        assert torch.allclose(fused, model.extract_bev(_clip([gap], 0)), atol=1e-5)


def test_streaming_refuses_skipped_frames():
    model = build()
    frames = [_frame(t) for t in range(3)]
    with torch.no_grad():
        model.extract_bev(dict(frames[0]))
        with pytest.raises(RuntimeError, match='SceneShardSampler'):
            model.extract_bev(dict(frames[2]))


@pytest.mark.parametrize('fusion', ['TemporalSelfAttention', 'ConcatConvFusion'])
def test_trains_on_clips_and_the_history_gets_gradients_through_the_fusion(fusion):
    model = build(fusion).train()
    frames = [_frame(t) for t in range(3)]
    batch = _clip(frames, 2)
    batch.update(hd.make_targets([3]))
    batch['gt_past'] = [torch.randn(3, 4, 2)]  # 4 past steps, the head reads the last K
    batch['gt_past_mask'] = [torch.tensor([[True] * 4, [False, False, True, True], [False] * 4])]
    losses = model(batch, mode='loss')
    assert 'temporal' not in batch and any(k.startswith('motion.') for k in losses)
    sum(v for k, v in losses.items() if 'loss' in k).backward()
    assert model.bev_encoder.fusion.parameters().__next__().grad is not None
    assert model.heads['motion'].obs_gru.weight_ih.grad.abs().sum() > 0
    with pytest.raises(KeyError, match='ClipDataset'):
        model(dict(frames[0]), mode='loss')


def test_nuscenes_temporal_config_builds_and_trains_on_a_clip():
    torch.manual_seed(0)
    model = DETECTORS.build(_shrink_temporal(hd.model_section('configs/quantify/quantify_r50_nuscenes_temporal.py')['model']))
    assert model.bev_encoder.motion is not None and model.heads['motion'].velocity_prior
    frames = [_frame(t) for t in range(3)]
    batch = _clip(frames, 2)
    batch.update(hd.make_targets([3]))
    losses = model.train()(batch, mode='loss')
    assert all(torch.isfinite(v) for v in losses.values()) and 'motion.loss_reg' in losses


def test_gru_consumes_exactly_the_valid_observed_steps():
    torch.manual_seed(0)
    head = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=8, bev_channels=8,
                                 hidden_dims=16, num_modes=3, fut_steps=5, past_steps=4)
    y = torch.randn(3, 5, 16)
    mask = torch.tensor([[True] * 5, [False, False, True, True, True], [False] * 4 + [True]])
    trajs, logits = head(y, mask)
    assert trajs.shape == (3, 3, 5, 2) and logits.shape == (3, 3)
    y2 = y.clone()
    y2[~mask] = torch.randn(int((~mask).sum()), 16) * 5  # change only masked steps
    t2, l2 = head(y2, mask)
    assert torch.allclose(t2, trajs) and torch.allclose(l2, logits)
    y3 = y.clone()
    y3[1, 2] += 1.0  # a valid observed step of agent 1
    t3, _ = head(y3, mask)
    assert torch.allclose(t3[[0, 2]], trajs[[0, 2]]) and not torch.allclose(t3[1], trajs[1])


def test_velocity_prior_extrapolates_the_box_velocity_and_offsets_reach_the_gru():
    torch.manual_seed(0)
    head = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=8, bev_channels=8,
                                 hidden_dims=16, num_modes=3, fut_steps=4, past_steps=2, velocity_prior=True)
    for dec in head.base.decoders:  # no learned displacement: only the prior is left
        torch.nn.init.zeros_(dec.weight)
        torch.nn.init.zeros_(dec.bias)
    y, mask = torch.randn(2, 3, 16), torch.ones(2, 3, dtype=torch.bool)
    velocity = torch.tensor([[4.0, -2.0], [0.0, 1.0]])
    trajs, _ = head(y, mask, velocity=velocity)
    t = torch.arange(1, 5, dtype=torch.float32) * 0.5
    expected = velocity[:, None, None] * t[None, None, :, None]  # (A, 1, T, 2)
    assert torch.allclose(trajs, expected.expand(-1, 3, -1, -1), atol=1e-6)
    offsets = torch.zeros(2, 3, 2)
    offsets[1, 0] = torch.tensor([-3.0, 0.0])  # agent 1 was 3 m behind one step ago
    _, logits0 = head(y, mask, torch.zeros(2, 3, 2), velocity)
    _, logits1 = head(y, mask, offsets, velocity)
    assert torch.allclose(logits0[0], logits1[0]) and not torch.allclose(logits0[1], logits1[1])


def test_free_modes_get_no_velocity_prior_and_train_as_their_own_group():
    torch.manual_seed(0)
    head = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=8, bev_channels=8, hidden_dims=16,
                                 num_modes=4, fut_steps=4, past_steps=2, velocity_prior=True, free_modes=3)
    y, mask = torch.randn(2, 3, 16), torch.ones(2, 3, dtype=torch.bool)
    velocity = torch.tensor([[4.0, -2.0], [0.0, 1.0]])
    free, _ = head(y, mask)
    trajs, _ = head(y, mask, velocity=velocity)
    t = torch.arange(1, 5, dtype=torch.float32) * 0.5
    assert torch.allclose(trajs[:, 0], free[:, 0] + velocity[:, None] * t[None, :, None], atol=1e-6)
    assert torch.equal(trajs[:, 1:], free[:, 1:])  # the free modes ignore the velocity
    moved, _ = head(y, mask, torch.randn(2, 3, 2), velocity)
    assert not torch.allclose(moved[:, 1:], trajs[:, 1:])  # ... but observe the past steps
    # losses: the prior group's and the free group's winner-takes-all terms, each from its own best mode
    gt, gmask = trajs[:, 0].detach() + 0.1, torch.ones(2, 4)
    losses = head._grouped_wta(trajs, torch.zeros(2, 4), gt, gmask)
    assert torch.isclose(losses['loss_reg'], torch.tensor(0.2), atol=1e-5)  # mode 0 is 0.1 m off per axis
    best_free = (trajs[:, 1:] - gt[:, None]).norm(dim=-1).mean(-1).argmin(1)
    l1 = (trajs[torch.arange(2), 1 + best_free] - gt).abs().sum(-1).mean()
    assert torch.isclose(losses['loss_reg_free'], l1, atol=1e-5)
    every = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), num_modes=4, velocity_prior=True)
    assert 'loss_reg_free' not in every._grouped_wta(trajs, torch.zeros(2, 4), gt, gmask)
    for bad in (dict(velocity_prior=True, free_modes=-1), dict(velocity_prior=True, free_modes=4), dict(free_modes=2)):
        with pytest.raises(ValueError, match='free_modes'):
            TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), num_modes=4, **bad)


def test_free_past_here_the_free_modes_observe_the_history_where_the_agent_is_now():
    torch.manual_seed(0)
    head = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=8, bev_channels=8, hidden_dims=16,
                                 num_modes=3, fut_steps=4, past_steps=2, velocity_prior=True, free_modes=2,
                                 free_past='here')
    y, mask = torch.randn(2, 3, 16), torch.ones(2, 3, dtype=torch.bool)
    here = (torch.randn(2, 3, 16), torch.tensor([[True, True, True], [False, True, True]]))
    velocity = torch.tensor([[4.0, -2.0], [0.0, 1.0]])
    trajs, _ = head(y, mask, torch.zeros(2, 3, 2), velocity, free_steps=here)
    # another track (steps, offsets, velocity) moves the prior mode only
    other, _ = head(torch.randn(2, 3, 16), mask, torch.randn(2, 3, 2), velocity * 3, free_steps=here)
    assert torch.allclose(other[:, 1:], trajs[:, 1:]) and not torch.allclose(other[:, 0], trajs[:, 0])
    # the history at the agent's spot moves the free modes only (agent 1's masked step changes nothing)
    y_here = here[0].clone()
    y_here[1, 0] += 5.0
    same, _ = head(y, mask, torch.zeros(2, 3, 2), velocity, free_steps=(y_here, here[1]))
    assert torch.equal(same, trajs)
    y_here[0, 0] += 5.0
    moved, _ = head(y, mask, torch.zeros(2, 3, 2), velocity, free_steps=(y_here, here[1]))
    assert torch.equal(moved[:, 0], trajs[:, 0]) and not torch.allclose(moved[0, 1:], trajs[0, 1:])
    with pytest.raises(ValueError, match='free_steps'):
        head(y, mask, velocity=velocity)
    with pytest.raises(ValueError, match='free_past'):
        TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), velocity_prior=True, free_past='here')
    # step_features of the free modes read each past frame at the agent's current centre
    temporal = dict(hist_raw=torch.randn(1, 2, 8, 20, 20), hist_valid=torch.tensor([[True, False]]),
                    prev2cur=torch.eye(4, dtype=torch.float64).expand(1, 2, 4, 4))
    centers = [torch.tensor([[3.0, -7.0]])]
    queries = [torch.randn(1, 8)]
    y_t, m_t = head.step_features(torch.randn(1, 8, 20, 20), temporal, queries, centers,
                                  [torch.randn(1, 2, 2) * 9], [torch.ones(1, 2, dtype=torch.bool)])
    y_f, m_f = head._free_steps(y_t, m_t, temporal, queries, centers)
    want = sample_bev(temporal['hist_raw'][0], centers[0][None].expand(2, 1, 2), (-40, -40, 40, 40))  # (k, A, C)
    assert torch.allclose(y_f[0, :2, 8:], want[:, 0]) and m_f.tolist() == [[True, False, True]]


def test_path_features_read_the_bev_where_each_mode_is_at_each_future_step():
    torch.manual_seed(0)
    head = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=8, bev_channels=8, hidden_dims=16,
                                 num_modes=2, fut_steps=4, past_steps=2, velocity_prior=True, free_modes=1,
                                 path_features=True)
    for dec in head.base.decoders:  # no learned displacement: each mode sits on its prior
        torch.nn.init.zeros_(dec.weight)
        torch.nn.init.zeros_(dec.bias)
    y, mask = torch.randn(2, 3, 16), torch.ones(2, 3, dtype=torch.bool)
    velocity = torch.tensor([[4.0, 0.0], [0.0, -2.0]])
    asked = []
    head(y, mask, velocity=velocity, path_lookup=lambda where: asked.append(where.clone()) or torch.zeros(2, 2, 8))
    t = torch.arange(4, dtype=torch.float32) * 0.5  # step t reads where the mode is after t steps
    expect = torch.stack([velocity[:, None] * t[None, :, None], torch.zeros(2, 4, 2)], 1)  # (A, K, T, 2): mode 1 is free
    assert torch.allclose(torch.stack(asked, 2), expect)
    bev = torch.randn(2, 8, 20, 20)
    centers = [torch.tensor([[1.0, 2.0]]), torch.tensor([[-3.0, 5.0]])]
    offsets = torch.randn(2, 2, 2) * 5
    got = head.bev_on_path(bev, centers)(offsets)
    want = torch.cat([sample_bev(bev[i:i + 1], (centers[i][:, None] + offsets[i:i + 1])[None], (-40, -40, 40, 40))[0]
                      for i in range(2)])
    assert got.shape == (2, 2, 8) and torch.allclose(got, want)
    # the BEV on the path changes the forecast (mode scores), the BEV elsewhere does not
    _, base = head(y, mask, velocity=velocity, path_lookup=head.bev_on_path(bev, centers))
    far = bev.clone()
    far[:, :, :2, :2] += 10.0  # a corner no mode reaches
    _, same = head(y, mask, velocity=velocity, path_lookup=head.bev_on_path(far, centers))
    near = bev.clone()
    near[:, :, 8:13, 8:13] += 10.0  # around the centres
    _, moved = head(y, mask, velocity=velocity, path_lookup=head.bev_on_path(near, centers))
    assert torch.allclose(same, base) and not torch.allclose(moved, base)


def test_single_frame_checkpoint_loads_with_new_parameters_listed(caplog):
    torch.manual_seed(0)
    single = DETECTORS.build(_fp32(hd.shrink(hd.model_section(TINY)['model'])))
    model = build()
    report = load_single_frame_weights(model, dict(state_dict=single.state_dict()), source='single.pth')
    new = report['newly_initialised']
    assert report['unexpected'] == [] and report['mismatched'] == []
    assert new and all(k.startswith(('bev_encoder.fusion.', 'bev_encoder.motion.', 'heads.motion.obs_gru.',
                                     'heads.motion.step_embed.', 'heads.motion.offset_proj.')) for k in new)
    assert any(k.startswith('bev_encoder.fusion.') for k in new) and 'heads.motion.obs_gru.weight_ih' in new
    sd, ref = model.state_dict(), single.state_dict()
    assert torch.equal(sd['bev_encoder.spatial.bev_queries.weight'], ref['bev_encoder.bev_queries.weight'])
    assert torch.equal(sd['heads.motion.base.decoders.0.weight'], ref['heads.motion.decoders.0.weight'])
    assert 'newly initialised' in caplog.text
    torch.manual_seed(0)
    fresh = DETECTORS.build(_shrink_temporal(hd.model_section(TINY_T)['model'])).eval()  # identity fusion
    load_single_frame_weights(fresh, single.state_dict())
    frames = [_frame(t) for t in range(3)]
    with torch.no_grad():
        assert torch.allclose(fresh.extract_bev(_clip(frames, 2)), single.eval().extract_bev(frames[2]), atol=1e-5)


def test_scene_shard_sampler_gives_whole_scenes_in_time_order():
    class _DS:
        infos = [dict(scene_token=s, timestamp=t) for s, t in
                 [('a', 2), ('a', 1), ('b', 5), ('c', 1), ('b', 6), ('c', 2)]]
    ranks = [[i for _, i in SceneShardSampler(_DS(), 2, r)] for r in range(2)]
    assert ranks == [[1, 0, 3, 5], [2, 4]]
    assert sorted(ranks[0] + ranks[1]) == list(range(6))


def test_gru_reads_each_past_step_where_the_agent_was_in_that_frame():
    """The head samples the *unwarped* history at the past position moved into that frame's ego frame."""
    head = TemporalGRUMotionHead(pc_range=(-40, -40, -1, 40, 40, 3), query_dims=4, bev_channels=2,
                                 hidden_dims=8, num_modes=2, fut_steps=3, past_steps=2)
    k, drive = 2, (20.0, 10.0)  # the ego drove +x: 20 m since frame 0, 10 m since frame 1
    prev2cur = torch.eye(4, dtype=torch.float64).repeat(1, k, 1, 1)
    prev2cur[0, :, 0, 3] = -torch.tensor(drive, dtype=torch.float64)  # a static point moves back in x
    past = torch.tensor([[[5.5, 3.5], [7.5, 3.5]]])  # (A=1, k, 2) in the current ego frame
    hist = torch.zeros(1, k, 2, 80, 80)  # 1 m cells, row = x + 40, col = y + 40
    for s in range(k):
        x_prev = past[0, s, 0] + drive[s]
        hist[0, s, 0, int(x_prev + 40), int(past[0, s, 1] + 40)] = s + 1.0
    temporal = dict(hist_raw=hist, hist_valid=torch.ones(1, k, dtype=torch.bool), prev2cur=prev2cur)
    y, mask = head.step_features(torch.zeros(1, 2, 80, 80), temporal, [torch.zeros(1, 4)],
                                 [torch.tensor([[9.5, 3.5]])], [past], [torch.ones(1, k, dtype=torch.bool)])
    assert y.shape == (1, k + 1, 6) and mask.all()
    assert torch.allclose(y[0, :k, 4], torch.tensor([1.0, 2.0]))  # each frame's own spike
    assert y[0, k, 4] == 0  # the current step reads the current BEV


def test_a_frame_without_kept_boxes_gets_empty_forecasts():
    """No agent (det.keep empty): (0, K, T, 2) trajectories, not a reshape error in the cascade."""
    pc = (-51.2, -51.2, -1.0, 51.2, 51.2, 3.0)
    head = TemporalGRUMotionHead(pc, query_dims=8, bev_channels=8, hidden_dims=16, past_steps=4,
                                 velocity_prior=True, free_modes=3, free_past='here', alternative_priors=True).eval()
    context = {'det.queries': torch.randn(1, 10, 8), 'det.boxes': torch.randn(1, 10, 9),
               'det.keep': [torch.zeros(0, dtype=torch.long)]}
    temporal = dict(hist_raw=torch.randn(1, 4, 8, 20, 20), hist_valid=torch.ones(1, 4, dtype=torch.bool),
                    prev2cur=torch.eye(4, dtype=torch.float64).repeat(1, 4, 1, 1))
    out = head.predict(torch.randn(1, 8, 20, 20), dict(temporal=temporal), context)
    assert out[0]['trajs'].shape == (0, 6, 12, 2) and out[0]['traj_scores'].shape == (0, 6)
