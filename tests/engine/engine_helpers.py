"""Shared helpers of the engine tests: write a toy config, run the CLI in a subprocess."""
from __future__ import annotations

import os
import subprocess
import sys

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
HERE = os.path.dirname(os.path.abspath(__file__))

TOY_CONFIG = """
custom_imports = dict(imports=['engine_toys'])
model = dict(type='ToyBEVDetector', embed_dims=8, dropout=0.1)
data = dict(samples_per_gpu={batch}, workers_per_gpu={workers},
            train=dict(type='ToyBEVDataset', num_samples={n_train}, split='train', sleep={sleep}),
            val=dict(type='ToyBEVDataset', num_samples={n_val}, split='val'),
            test=dict(type='ToyBEVDataset', num_samples={n_val}, split='val'))
optimizer = dict(type='AdamW', lr=1e-2, weight_decay=0.01,
                 paramwise_cfg=dict(custom_keys={{'img_backbone': dict(lr_mult=0.1)}}))
lr_config = dict(policy='cosine', warmup_iters=2, warmup_ratio=0.1, min_lr_ratio=0.01)
grad_clip = dict(max_norm=35)
accumulate_steps = {accum}
runner = dict(max_epochs={epochs})
evaluation = dict(interval=1, metrics=[dict(type='ToyMapMetric')], save_best='toy/map_score')
checkpoint_config = dict(interval=1, iter_interval={iter_interval})
log_config = dict(interval=1)
seed = 0
"""


def write_config(tmp_path, name='toy.py', batch=2, workers=0, n_train=8, n_val=5, sleep=0.0,
                 accum=1, epochs=1, iter_interval=0, extra=''):
    path = os.path.join(str(tmp_path), name)
    with open(path, 'w') as f:
        f.write(TOY_CONFIG.format(batch=batch, workers=workers, n_train=n_train, n_val=n_val,
                                  sleep=sleep, accum=accum, epochs=epochs,
                                  iter_interval=iter_interval) + extra)
    return path


def env():
    e = dict(os.environ)
    e['PYTHONPATH'] = os.pathsep.join([ROOT, HERE, e.get('PYTHONPATH', '')])
    e['OMP_NUM_THREADS'] = '1'
    return e


def tool(name):
    return [sys.executable, os.path.join(ROOT, 'tools', name)]


def run_tool(name, *args, timeout=120, check=True):
    proc = subprocess.run(tool(name) + [str(a) for a in args], env=env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f'{name} {args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}')
    return proc


def weights(path):
    return torch.load(path, weights_only=True)['state_dict']


def load_tool(name):
    """Import ``tools/<name>.py`` as a module (to call its ``main(argv)`` in this process)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(f'bevstack_tool_{name}',
                                                  os.path.join(ROOT, 'tools', f'{name}.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def call_tool(name, *args):
    """``tools/<name>.py`` main() in this process; returns its exit code."""
    return load_tool(name).main([str(a) for a in args])
