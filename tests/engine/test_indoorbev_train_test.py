"""IndoorBEV from its configs (issue 26): 2 iterations of the tiny config on the tiny indoor world through
tools/train.py, then tools/test.py prints the per-class table and writes the flat metric keys; the full and
the _box configs build their datasets."""
import json
import os

import pytest
import torch

from bevstack.demos.indoorbev import KEYS, render_pngs, verdict
from engine_helpers import ROOT, call_tool, run_tool

CONFIGS = os.path.join(ROOT, 'configs', 'indoorbev')


def test_two_iterations_of_the_tiny_config_then_test(indoor_world, tmp_path, capsys):
    wd = tmp_path / 'wd'
    opts = [f'data_root={indoor_world}', 'runner.max_iters=2', 'lr_config.warmup_iters=1', 'log_config.interval=1']
    assert call_tool('train', os.path.join(CONFIGS, 'indoorbev_tiny_synthetic.py'), '--work-dir', wd,
                     '--cfg-options', *opts) == 0
    records = [json.loads(x) for x in (wd / 'metrics.jsonl').read_text().splitlines()]
    train = [r for r in records if r['mode'] == 'train']
    assert [r['iter'] for r in train] == [1, 2] and 'mask.loss_dice' in train[0] and 'mask.loss_cls_d0' in train[0]
    assert any(r['mode'] == 'val' and 'indoorbev/PQ' in r for r in records)
    assert torch.load(wd / 'latest.pth', weights_only=True)['meta']['iter'] == 2
    out = tmp_path / 'test'
    capsys.readouterr()
    assert call_tool('test', wd / 'config.py', wd / 'latest.pth', '--work-dir', out) == 0
    printed = capsys.readouterr().out
    header = next(line for line in printed.splitlines() if line.startswith('indoorbev (%)'))
    assert header.split()[2:] == ['AP50', 'AP75', 'IoU', 'PQ', 'SQ', 'RQ']
    assert any(line.startswith('chair') for line in printed.splitlines())
    metrics = json.loads((out / 'metrics.json').read_text())
    for key in KEYS:  # the demo's flat keys: fractions (None where a figure has no instance)
        value = metrics[key]
        assert value is None or 0.0 <= value <= 1.0, key
    pngs = render_pngs(str(wd / 'config.py'), str(wd / 'latest.pth'), str(tmp_path / 'vis'), n=1)
    assert len(pngs) == 1 and os.path.getsize(pngs[0]) > 10_000


def test_demo_verdict_names_every_floor():
    good = {'indoorbev/AP50': 0.6, 'indoorbev/PQ': 0.45, 'indoorbev/mIoU_irregular_mask': 0.7,
            'indoorbev/mIoU_irregular_boxfootprint': 0.6}
    lines, ok = verdict(good, 12.0)
    assert ok and len(lines) == 4 and all(line.endswith('ok') for line in lines)
    lines, ok = verdict(dict(good, **{'indoorbev/mIoU_irregular_boxfootprint': 0.68}), 25.0)
    assert not ok and [line.endswith('NOT MET') for line in lines] == [False, False, True, True]
    assert not verdict({}, 1.0)[1]


@pytest.mark.parametrize('name,grid,footprint', [('indoorbev_swin_indoor.py', (512, 512), 'polygon'),
                                                 ('indoorbev_tiny_synthetic_box.py', (128, 128), 'box')])
def test_configs_build_their_data_on_the_model_grid(indoor_world, name, grid, footprint):
    from bevstack.config import Config
    from bevstack.engine.build import build_dataset, register_builtins
    register_builtins()
    cfg = Config.fromfile(os.path.join(CONFIGS, name))
    assert cfg.optimizer['type'] == 'AdamW' and cfg.lr_config['policy'] == 'cosine' and cfg.lr_config['warmup_iters']
    data = dict(cfg.data)
    data['test'] = dict(data['test'], data_root=str(indoor_world))
    sample = build_dataset(data, 'test')[0]
    assert sample['gt_masks'].shape[1:] == grid
    raster = [t for t in cfg.data['test']['pipeline'] if t['type'] == 'RasterizeFootprints'][0]
    assert raster['footprint'] == footprint


def _benchmark_json(capsys, *args, fresh_process=False):
    cmd = (os.path.join(CONFIGS, 'indoorbev_tiny_synthetic.py'), '--threads', '1') + args
    if fresh_process:
        return json.loads(run_tool('benchmark.py', *cmd).stdout.strip().splitlines()[-1])
    capsys.readouterr()
    assert call_tool('benchmark', *cmd) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_benchmark_backbone_flops_grow_linearly_with_the_cells(capsys):
    base = _benchmark_json(capsys, '--flops-only')
    wide = _benchmark_json(capsys, '--flops-only', '--cfg-options', 'pc_range=(-6.4,-3.2,-0.35,6.4,3.2,2.0)')
    assert base['grid'] == [128, 128] and wide['grid'] == [256, 128]
    assert abs(wide['backbone_gflops'] / base['backbone_gflops'] - 2.0) <= 0.1  # the floor
    # the CPU peak is the rise of the max RSS, which memory freed earlier in this process can hide: a fresh one
    step = _benchmark_json(capsys, '--train-step', '--with-cp', fresh_process=True)
    assert step['with_cp'] and step['train_peak_mem_mb'] > 0
