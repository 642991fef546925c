"""tools/export.py + tools/test.py --backend onnxruntime on the fixture world: the eager metrics;
a checkpoint of another config is refused with its keys."""
import json

import pytest
import torch

from deploy_helpers import IMG_HW, SMALL, TINY, load_tool, small_model

METRICS = "[{'type': 'NuScenesDetectionMetric'}, {'type': 'BEVMapSegMetric'}, {'type': 'MotionMetric'}]"


def _data_options(root, info):
    opts = [f'evaluation.metrics={METRICS}', 'data.samples_per_gpu=1']
    for split in ('val', 'test'):
        opts += [f'data.{split}.data_root={root}', f'data.{split}.info_path={info}',
                 f'data.{split}.pipeline.1.final_size=({IMG_HW[0]},{IMG_HW[1]})']
    return opts


def test_test_py_onnxruntime_backend_gives_the_eager_metrics(synthetic_root, synthetic_info_path, tmp_path, capsys):
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=small_model(seed=3).state_dict()), ckpt)
    export, test = load_tool('export'), load_tool('test')
    out = tmp_path / 'onnx'
    opts = SMALL + _data_options(synthetic_root, synthetic_info_path)
    # the hit sets baked from the val split's calibrations: the graph samples only the queries they see
    assert export.main([TINY, str(ckpt), '--out', str(out), '--img-size', *map(str, IMG_HW),
                        '--hit-sets', 'val', '--cfg-options', *opts]) == 0
    hit_sets = json.loads((out / 'export.json').read_text())['hit_sets']
    assert hit_sets['calibrations'] >= 2 and hit_sets['sampled'] < hit_sets['every_query']
    metrics = {}
    for backend in ('torch', 'onnxruntime'):
        wd = tmp_path / backend
        assert test.main([TINY, str(ckpt), '--work-dir', str(wd), '--backend', backend, '--onnx',
                          str(out / 'model.onnx'), '--cfg-options', *opts]) == 0
        metrics[backend] = json.loads((wd / 'metrics.json').read_text())
    eager, ort = metrics['torch'], metrics['onnxruntime']
    assert set(eager) == set(ort) and {'det/NDS', 'map/mIoU', 'motion/minADE'} <= set(eager)
    for key, value in eager.items():
        assert (value is None and ort[key] is None) or abs(ort[key] - value) <= 1e-4, key
    capsys.readouterr()
    load_tool('benchmark').main([TINY, '--checkpoint', str(ckpt), '--img-size', *map(str, IMG_HW), '--samples', '1',
                                 '--warmup', '0', '--backend', 'onnxruntime', '--onnx', str(out / 'model.onnx'),
                                 '--cfg-options', *SMALL])
    timed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])  # the eager run's JSON keys, timed by ORT
    assert timed['backend'].startswith('onnxruntime') and timed['latency_ms_median'] > 0 and timed['gflops'] > 0
    assert test.main([TINY, str(ckpt), '--work-dir', str(tmp_path / 'x'), '--backend', 'onnxruntime',
                      '--cfg-options', *opts]) == 2
    assert '--onnx DIR/model.onnx' in capsys.readouterr().err


def test_export_refuses_a_checkpoint_of_another_config(tmp_path, capsys):
    ckpt = tmp_path / 'other.pth'
    state = small_model().state_dict()
    state.pop('heads.map.classifier.bias')
    state['extra.weight'] = torch.zeros(1)
    torch.save(dict(state_dict=state), ckpt)
    export = load_tool('export')
    assert export.main([TINY, str(ckpt), '--out', str(tmp_path / 'o'), '--cfg-options', *SMALL]) == 2
    err = capsys.readouterr().err
    assert 'heads.map.classifier.bias' in err and 'extra.weight' in err


@pytest.mark.parametrize('argv', [[], ['x.pth', '--random-weights', '0']])
def test_export_needs_exactly_one_weight_source(argv, tmp_path, capsys):
    assert load_tool('export').main([TINY, *argv, '--out', str(tmp_path)]) == 2
    assert 'exactly one' in capsys.readouterr().err


@pytest.mark.parametrize('config', ['configs/indoorbev/indoorbev_tiny_synthetic.py',
                                    'configs/semelev/pointbev_semelev_r18_synthetic_tiny.py'])
def test_benchmark_py_names_the_script_that_times_another_familys_export(config, tmp_path, capsys):
    """tools/benchmark.py --backend onnxruntime times the camera detector's export; other families are not
    silently timed eagerly: the error names the family's side-by-side script."""
    rc = load_tool('benchmark').main([config, '--backend', 'onnxruntime', '--onnx', str(tmp_path / 'model.onnx')])
    assert rc != 0
    err = capsys.readouterr().err
    assert 'timed against eager by' in err and ('indoorbev_bench' in err or 'benchmark_deploy_maps' in err)
