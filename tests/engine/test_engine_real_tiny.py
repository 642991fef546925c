"""The real parts through the CLI: 2 iterations of the tiny Quantify config on the fixture world,
then tools/test.py (the submission loads in the devkit; metrics.json has the leaderboard keys)."""
import json
import os

import torch

from engine_helpers import ROOT, call_tool, run_tool

CONFIG = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny.py')
METRICS = "[{'type': 'NuScenesDetectionMetric'}, {'type': 'BEVMapSegMetric'}, {'type': 'MotionMetric'}]"


def _overrides(root, info):
    """The tiny config, smaller still (64x112 images, 25x25 BEV, 20 boxes), on the fixture world."""
    opts = ['data.samples_per_gpu=1', 'runner.max_epochs=1', 'runner.max_iters=2',
            'lr_config.warmup_iters=1', f'evaluation.metrics={METRICS}', 'val_interval=1',
            'evaluation.save_best=det/NDS', 'model.heads.det.max_num=20', 'log_config.interval=1',
            'model.bev_encoder.bev_h=25', 'model.bev_encoder.bev_w=25',
            # the synthetic_tiny dataset rasterises the map at 0.3 m: 200 x 100 cells
            'model.heads.map.map_size=(200,100)', 'model.heads.map.num_upsample=2']
    for split in ('train', 'val', 'test'):
        opts += [f'data.{split}.data_root={root}', f'data.{split}.info_path={info}',
                 f'data.{split}.pipeline.1.final_size=(64,112)']
    return opts


def test_two_iterations_of_the_tiny_config_then_test(synthetic_root, synthetic_info_path, tmp_path,
                                                    capsys):
    opts = _overrides(synthetic_root, synthetic_info_path)
    wd = tmp_path / 'wd'
    run_tool('train.py', CONFIG, '--work-dir', wd, '--cfg-options', *opts, timeout=400)
    records = [json.loads(x) for x in (wd / 'metrics.jsonl').read_text().splitlines()]
    train = [r for r in records if r['mode'] == 'train']
    assert [r['iter'] for r in train] == [1, 2] and 'det.loss_heatmap' in train[0]
    assert any(r['mode'] == 'val' and 'det/NDS' in r for r in records)
    ckpt = torch.load(wd / 'latest.pth', weights_only=True)
    assert ckpt['meta']['iter'] == 2
    out = tmp_path / 'test'
    capsys.readouterr()
    assert call_tool('test', wd / 'config.py', wd / 'latest.pth', '--work-dir', out) == 0
    printed = capsys.readouterr().out
    assert 'Table I' in printed and 'Table II' in printed and 'Table III' in printed
    metrics = json.loads((out / 'metrics.json').read_text())
    for key in ('det/mAP', 'det/NDS', 'det/mATE', 'det/AP/car', 'map/IoU/divider', 'map/mIoU',
                'motion/minADE', 'motion/minFDE', 'motion/MR', 'motion/EPA',
                'motion/minADE_zero_motion'):
        assert key in metrics, key
    from nuscenes.eval.common.loaders import load_prediction
    from nuscenes.eval.detection.data_classes import DetectionBox
    boxes, meta = load_prediction(str(out / 'results_nusc.json'), 500, DetectionBox)
    with open(out / 'results_nusc.json') as f:
        tokens = set(json.load(f)['results'])
    import bevstack.datasets  # noqa: F401
    from bevstack.registry import DATASETS
    val = DATASETS.build(dict(type='NuScenesDataset', data_root=str(synthetic_root),
                              version='v1.0-mini', split='mini_val', info_path=synthetic_info_path))
    assert tokens == {r['token'] for r in val.infos}  # keyed by every sample token of the split
    assert meta['use_camera'] and set(boxes.sample_tokens) <= tokens
