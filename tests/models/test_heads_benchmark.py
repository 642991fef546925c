"""tools/benchmark.py: the JSON line has the promised keys and meta-device FLOPs equal a real pass."""
import importlib.util
import json
import os

import torch
from torch.utils.flop_counter import FlopCounterMode

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = importlib.util.spec_from_file_location('heads_benchmark_tool', os.path.join(ROOT, 'tools', 'benchmark.py'))
bench = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(bench)

TINY = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny.py')
SMALL = ['model.bev_encoder.bev_h=12', 'model.bev_encoder.bev_w=12', 'model.heads.det.max_num=10',
         'model.heads.det.max_num=8']


def test_benchmark_json_line(capsys):
    bench.main([TINY, '--samples', '2', '--img-size', '32', '64', '--cfg-options', *SMALL])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for key in ('params_m', 'gflops', 'latency_ms_median', 'fps', 'peak_mem_mb'):
        assert result[key] > 0, key
    assert result['input'].startswith('random input 32x64')
    assert set(result['gflops_by_part']) >= {'img_backbone', 'bev_encoder', 'heads.det', 'heads.map', 'heads.motion'}


def test_meta_flops_equal_a_real_predict_pass():
    cfg, _ = bench.load_config(TINY, SMALL)
    model = bench.MODELS.build(cfg['model']).eval().requires_grad_(False)
    batch = bench.random_batch((32, 64))
    counted = bench.count_flops(model, batch)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        out = model(batch, mode='predict')
    assert out[0]['trajs'].shape[0] == 8  # the motion head ran on max_num agents, as counted
    assert abs(counted['gflops'] - counter.get_total_flops() / 1e9) < 1e-3


def test_strip_args_keeps_values_equal_to_dropped_ones():
    argv = ['a.py', '--samples', '3', '--compare', 'b.py', '--rounds', '3']
    assert bench._strip_args(argv, ('--compare', '--rounds'), 'a.py') == ['--samples', '3']
