"""tools/benchmark.py streaming mode: a temporal config is timed frame by frame over one fake scene."""
import importlib.util
import json
import os

import numpy as np
import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = importlib.util.spec_from_file_location('temporal_benchmark_tool', os.path.join(ROOT, 'tools', 'benchmark.py'))
bench = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(bench)

CFG_DIR = os.path.join(ROOT, 'configs', 'quantify')
TEMPORAL = os.path.join(CFG_DIR, 'quantify_r18_synthetic_tiny_temporal.py')
SINGLE = os.path.join(CFG_DIR, 'quantify_r18_synthetic_tiny.py')
HEADS = ['model.heads.det.max_num=8']
SMALL_T = ['model.bev_encoder.spatial.bev_h=12', 'model.bev_encoder.spatial.bev_w=12'] + HEADS
SMALL_S = ['model.bev_encoder.bev_h=12', 'model.bev_encoder.bev_w=12'] + HEADS


def _json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_temporal_config_streams_automatically(capsys):
    bench.main([TEMPORAL, '--samples', '2', '--img-size', '32', '64', '--cfg-options', *SMALL_T])
    result = _json(capsys)
    for key in ('params_m', 'gflops', 'latency_ms_median', 'fps', 'peak_mem_mb'):
        assert result[key] > 0, key
    # 4 history frames: frames 0-3 fill the cache, frames 4 and 5 are timed
    assert result['stream'] == dict(frames=6, warmup_frames=4, timed_frames=2, streaming_model=True,
                                    scene='0.5 s and 2.5 m per frame')
    assert len(result['latency_ms_all']) == 2
    assert 'streamed: 6 frames' in result['input']


def test_stream_frames_fill_the_history_of_a_temporal_model():
    cfg, _ = bench.load_config(TEMPORAL, SMALL_T)
    model = bench.MODELS.build(cfg['model']).eval()
    frames = bench.stream_batches(bench.random_batch((32, 64)), 6, noise=True)
    metas = [f['metas'][0] for f in frames]
    assert {m['scene_token'] for m in metas} == {'benchmark-scene'}
    assert [m['frame_idx'] for m in metas] == list(range(6))
    assert np.all(np.diff([m['timestamp'] for m in metas]) == 500_000)
    xs = [np.asarray(m['ego2global'])[0, 3] for m in metas]
    assert np.allclose(np.diff(xs), 2.5)  # the ego drives forward
    assert not torch.equal(frames[0]['img'], frames[1]['img'])
    valid = []
    with torch.no_grad():
        for frame in frames:
            batch = dict(frame)
            model.extract_bev(batch)
            valid.append(int(batch['temporal']['hist_valid'].sum()))
    assert valid == [0, 1, 2, 3, 4, 4]  # warm (full history) from frame 4 on, as the benchmark times


def test_single_frame_config_streams_on_request_for_a_side_by_side(capsys):
    bench.main([SINGLE, '--stream', '3', '--img-size', '32', '64', '--cfg-options', *SMALL_S])
    result = _json(capsys)
    assert result['stream']['streaming_model'] is False
    assert result['stream']['timed_frames'] == 2 and len(result['latency_ms_all']) == 2


def test_too_short_a_stream_is_refused(capsys):
    assert bench.main([TEMPORAL, '--stream', '4', '--flops-only', '--img-size', '32', '64',
                       '--cfg-options', *SMALL_T]) == 2  # bad options: rc 2 (bevstack.cli)
    assert '--stream 4 leaves no timed frame' in capsys.readouterr().err
