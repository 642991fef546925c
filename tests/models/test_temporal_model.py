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
    assert model.bev_encoder.motion is not None and model.history_velocity is not None
    frames = [_frame(t) for t in range(3)]
    batch = _clip(frames, 2)
    batch.update(hd.make_targets([3]))
    batch['gt_past'], batch['gt_past_mask'] = [torch.randn(3, 4, 2)], [torch.ones(3, 4, dtype=torch.bool)]
    losses = model.train()(batch, mode='loss')
    assert all(torch.isfinite(v) for v in losses.values()) and 'motion.loss_reg' in losses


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
