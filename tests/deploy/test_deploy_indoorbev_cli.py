"""tools/export.py on the tiny IndoorBEV config (random weights) + tools/test.py --backend onnxruntime on the
tiny indoor world: the eager BEVMaskMetric figures."""
import json
import os

import pytest
import torch

from deploy_helpers import load_tool, metrics_of_both_backends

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
    torch.manual_seed(1)  # random weights whose segments cover GT classes on this world
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=build_model(load_config(CONFIG, HEAD).get('model')).state_dict()), ckpt)
    out = tmp_path / 'onnx'
    # the world's scans have 6000 rays (fewer in range): N_max 8192 takes them whole
    assert load_tool('export').main([CONFIG, str(ckpt), '--out', str(out), '--cfg-options', *HEAD,
                                     '+deploy.max_points=8192']) == 0
    manifest = json.loads((out / 'export.json').read_text())
    assert manifest['kind'] == 'indoorbev' and manifest['inputs']['points']['shape'] == [1, 8192, 4]
    opts = HEAD + [f'data_root={indoor_world}', 'data.samples_per_gpu=1']
    eager, _ = metrics_of_both_backends(CONFIG, ckpt, out / 'model.onnx', opts, tmp_path)
    assert 'indoorbev/PQ' in eager and eager['indoorbev/mIoU'] > 0  # segments kept
