"""IndoorBEV from its configs (issue 26): 2 iterations of the tiny config on the tiny indoor world through
tools/train.py, then tools/test.py prints the per-class table and writes the flat metric keys; the full and
the _box configs build their datasets."""
import json
import os

import pytest
import torch

from engine_helpers import ROOT, call_tool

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
    for key in ('AP50', 'AP75', 'mIoU', 'PQ', 'SQ', 'RQ'):
        value = metrics[f'indoorbev/{key}']
        assert value is None or 0.0 <= value <= 1.0, key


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
