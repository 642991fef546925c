"""Shared pieces of the deploy tests: the tiny config made smaller, fixture batches, tool mains."""
from __future__ import annotations

import copy
import importlib.util
import os

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny.py')
STD = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny_std_attn.py')
IMG_HW = (64, 112)
PC = (-51.2, -51.2, -1.0, 51.2, 51.2, 3.0)
# the tiny config smaller still: 25 x 25 BEV, 20 boxes, fp32 (bf16 autocast off on every host)
SMALL = ['model.bev_encoder.bev_h=25', 'model.bev_encoder.bev_w=25', 'model.heads.det.max_num=20',
         'model.img_precision=None', 'model.heads.det.conv_precision=None']
QUERY_HEAD = dict(type='QuantifyDetHead', pc_range=PC, embed_dims=64, num_query=30, num_layers=1, num_heads=4,
                  ffn_dims=64, max_num=20, post_center_range=(-61.2, -61.2, -10.0, 61.2, 61.2, 10.0))


def small_model(config: str = TINY, det: dict = None, seed: int = 0, options=SMALL):
    """The config's model with ``options`` (and ``det`` as its detection head), random weights."""
    from bevstack.config import Config, parse_cfg_options
    from bevstack.engine import build_model
    from bevstack.engine.build import register_builtins
    register_builtins()
    cfg = Config.fromfile(config)
    cfg.merge_from_dict(parse_cfg_options(list(options)))
    model_cfg = cfg.to_dict()['model']
    if det is not None:
        model_cfg['heads']['det'] = copy.deepcopy(det)
    torch.manual_seed(seed)
    return build_model(model_cfg).eval()


def fixture_batches(dataset_cfg: dict, indices=(0, 1)):
    """Collated single-sample batches of the fixture world at IMG_HW."""
    from bevstack.datasets import collate
    from bevstack.registry import DATASETS
    cfg = copy.deepcopy(dataset_cfg)
    cfg['pipeline'][1]['final_size'] = IMG_HW
    dataset = DATASETS.build(cfg)
    return [collate([dataset[i]]) for i in indices]


def load_tool(name: str):
    """tools/<name>.py as a module (its ``main(argv)``)."""
    spec = importlib.util.spec_from_file_location(f'bevstack_tool_{name}', os.path.join(ROOT, 'tools', f'{name}.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def metrics_of_both_backends(config: str, ckpt, onnx, opts, tmp_path):
    """tools/test.py's metrics.json with the torch and the onnxruntime backend: (eager, ort), both checked to
    hold the same keys and to agree within 1e-4 (None where both are None)."""
    import json
    metrics = {}
    for backend in ('torch', 'onnxruntime'):
        wd = tmp_path / backend
        assert load_tool('test').main([config, str(ckpt), '--work-dir', str(wd), '--backend', backend, '--onnx',
                                       str(onnx), '--cfg-options', *opts]) == 0
        metrics[backend] = json.loads((wd / 'metrics.json').read_text())
    eager, ort = metrics['torch'], metrics['onnxruntime']
    assert set(eager) == set(ort), sorted(set(eager) ^ set(ort))
    for key, value in eager.items():
        assert (value is None and ort[key] is None) or abs(ort[key] - value) <= 1e-4, key
    return eager, ort
