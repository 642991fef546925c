"""tools/export.py on the tiny IndoorBEV config (random weights) + tools/test.py --backend onnxruntime on the
tiny indoor world: the eager BEVMaskMetric figures."""
import json
import os

import pytest
import torch

from deploy_helpers import load_tool

pytest.importorskip('onnxruntime')

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIG = os.path.join(ROOT, 'configs', 'indoorbev', 'indoorbev_tiny_synthetic.py')
# random weights score ~1 / 10: a low threshold and overlap rule so that segments are kept and scored
HEAD = ['model.head.num_queries=8', 'model.head.score_threshold=0.11', 'model.head.overlap_threshold=0.2']


def test_test_py_onnxruntime_backend_gives_the_eager_mask_metrics(indoor_world, tmp_path):
    from bevstack.engine import build_model
    from bevstack.engine.build import register_builtins
    from bevstack.cli import load_config
    register_builtins()
    torch.manual_seed(4)
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=build_model(load_config(CONFIG, HEAD).get('model')).state_dict()), ckpt)
    out = tmp_path / 'onnx'
    # the world's scans have 6000 rays (fewer in range): N_max 8192 takes them whole
    assert load_tool('export').main([CONFIG, str(ckpt), '--out', str(out), '--cfg-options', *HEAD,
                                     '+deploy.max_points=8192']) == 0
    manifest = json.loads((out / 'export.json').read_text())
    assert manifest['kind'] == 'indoorbev' and manifest['inputs']['points']['shape'] == [1, 8192, 4]
    opts = HEAD + [f'data_root={indoor_world}', 'data.samples_per_gpu=1']
    metrics = {}
    for backend in ('torch', 'onnxruntime'):
        wd = tmp_path / backend
        assert load_tool('test').main([CONFIG, str(ckpt), '--work-dir', str(wd), '--backend', backend, '--onnx',
                                       str(out / 'model.onnx'), '--cfg-options', *opts]) == 0
        metrics[backend] = json.loads((wd / 'metrics.json').read_text())
    eager, ort = metrics['torch'], metrics['onnxruntime']
    assert set(eager) == set(ort) and 'indoorbev/PQ' in eager and eager['indoorbev/mIoU'] > 0  # segments kept
    for key, value in eager.items():
        assert (value is None and ort[key] is None) or abs(ort[key] - value) <= 1e-4, key
