"""The temporal tiny config trains 2 iterations on clips and tests (streaming) through the CLI.

A copy of the fixture world (noise JPEGs fill in any camera file it lacks, e.g. when it is built
without rendering) with a custom split: one mini_train scene (4 key frames, batch 2) makes exactly
2 iterations, and mini_val (one scene) streams in batches of 2 frames.
"""
import json
import os
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIG = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny_temporal.py')


@pytest.fixture(scope='module')
def world_with_images(synthetic_root, tmp_path_factory):
    root = str(tmp_path_factory.mktemp('temporal_world') / 'world')
    shutil.copytree(str(synthetic_root), root, ignore=shutil.ignore_patterns('bevstack_infos_*'))
    rng = np.random.default_rng(0)
    with open(os.path.join(root, 'v1.0-mini', 'sample_data.json')) as f:
        for rec in json.load(f):
            path = os.path.join(root, rec['filename'])
            if rec['fileformat'] in ('jpg', 'png') and rec['is_key_frame'] and not os.path.isfile(path):
                os.makedirs(os.path.dirname(path), exist_ok=True)
                cv2.imwrite(path, rng.integers(0, 255, (rec['height'], rec['width'], 3), dtype=np.uint8))
    from nuscenes.utils.splits import create_splits_scenes
    with open(os.path.join(root, 'v1.0-mini', 'scene.json')) as f:
        names = [s['name'] for s in json.load(f)]
    train = [n for n in names if n in create_splits_scenes()['mini_train']]
    with open(os.path.join(root, 'v1.0-mini', 'splits.json'), 'w') as f:
        json.dump({'clip_train': train[:1]}, f)
    return root


def _run(tool, *args):
    env = dict(os.environ, PYTHONPATH=ROOT, OMP_NUM_THREADS='1')
    proc = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', tool)] + [str(a) for a in args],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f'{tool} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}'
    return proc


def test_temporal_tiny_config_trains_two_iterations_and_tests_streaming(world_with_images, tmp_path):
    small = (64, 112)
    opts = [f'data_root={world_with_images}', 'runner.max_epochs=1', 'val_interval=1',
            'log_config.interval=1', 'checkpoint_config.iter_interval=0',
            "evaluation.metrics=[{'type':'MotionMetric'},{'type':'BEVMapSegMetric'}]"]
    for split in ('train', 'val', 'test'):
        opts += [f'data.{split}.data_root={world_with_images}', f'data.{split}.pipeline.1.final_size={small}']
    opts += ['data.train.split=clip_train', 'model.bev_encoder.spatial.bev_h=40', 'model.bev_encoder.spatial.bev_w=40',
             'model.heads.det.max_num=30']
    wd = tmp_path / 'wd'
    _run('train.py', CONFIG, '--work-dir', wd, '--cfg-options', *opts)
    with open(wd / 'metrics.jsonl') as f:
        records = [json.loads(line) for line in f]
    train = [r for r in records if 'loss' in r]
    assert [r['iter'] for r in train] == [1, 2]
    assert all(np.isfinite(r['loss']) and any(k.startswith('motion.') for k in r) for r in train)
    assert any('motion/minADE' in r for r in records)  # the streamed validation scored trajectories
    _run('test.py', wd / 'config.py', wd / 'latest.pth', '--work-dir', tmp_path / 'test')
    metrics = json.loads((tmp_path / 'test' / 'metrics.json').read_text())
    assert 'motion/minADE' in metrics and any(k.startswith('map/') for k in metrics)
