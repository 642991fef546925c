"""The train / test commands end to end on the stand-ins: outputs, exact resume after SIGKILL and
Ctrl-C, the NaN guard, the AMP message and DDP equivalence (subprocesses, a few seconds each)."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from engine_helpers import ROOT, call_tool, env, run_tool, tool, weights, write_config

RESUME_KW = dict(batch=2, n_train=16, epochs=2, iter_interval=1, sleep=0.02)  # 8 iterations/epoch


def _records(work_dir, mode='train'):
    path = os.path.join(work_dir, 'metrics.jsonl')
    if not os.path.exists(path):
        return []
    with open(path) as f:
        lines = [json.loads(x) for x in f.read().splitlines() if x.strip()]
    return [r for r in lines if r.get('mode') == mode]


def _start_and_wait(cfg, work_dir, until_iter):
    proc = subprocess.Popen(tool('train.py') + [cfg, '--work-dir', work_dir, '--deterministic'],
                            env=env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 60
    while time.time() < deadline:
        if any(r['iter'] >= until_iter for r in _records(work_dir)):
            return proc
        if proc.poll() is not None:
            raise AssertionError(f'training ended early: {proc.communicate()}')
        time.sleep(0.01)
    proc.kill()
    raise AssertionError('training did not reach the wanted iteration')


@pytest.fixture(scope='module')
def reference(tmp_path_factory):
    """An uninterrupted deterministic run of the resume config."""
    tmp = tmp_path_factory.mktemp('reference')
    cfg = write_config(tmp, **RESUME_KW)
    run_tool('train.py', cfg, '--work-dir', tmp / 'wd', '--deterministic')
    return cfg, weights(tmp / 'wd' / 'latest.pth')


def _assert_resumed_mid_epoch_and_equal(work_dir, cfg, ref_weights):
    ckpt = torch.load(os.path.join(work_dir, 'latest.pth'), weights_only=True)
    assert 0 < ckpt['meta']['inner_iter'] < 8, ckpt['meta']  # the stop fell inside an epoch
    run_tool('train.py', cfg, '--work-dir', work_dir, '--deterministic', '--resume', 'auto')
    with open(os.path.join(work_dir, 'log.txt')) as f:
        assert f'resumed from {os.path.join(work_dir, "latest.pth")}' in f.read()
    got = weights(os.path.join(work_dir, 'latest.pth'))
    assert got.keys() == ref_weights.keys()
    for k in got:
        assert torch.equal(got[k], ref_weights[k]), k


def test_sigkill_mid_epoch_then_resume_auto_gives_identical_weights(tmp_path, reference):
    cfg, ref = reference
    wd = str(tmp_path / 'wd')
    proc = _start_and_wait(cfg, wd, until_iter=3)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    _assert_resumed_mid_epoch_and_equal(wd, cfg, ref)


def test_ctrl_c_saves_and_exits_cleanly_then_resumes_exactly(tmp_path, reference):
    cfg, ref = reference
    wd = str(tmp_path / 'wd')
    proc = _start_and_wait(cfg, wd, until_iter=2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert 'continue with --resume auto' in out and 'Traceback' not in err
    _assert_resumed_mid_epoch_and_equal(wd, cfg, ref)


def test_two_iteration_train_then_test_through_the_cli(tmp_path, capsys):
    cfg = write_config(tmp_path, batch=2, n_train=4, n_val=5)
    wd = tmp_path / 'wd'
    run_tool('train.py', cfg, '--work-dir', wd, '--cfg-options', 'model.embed_dims=6')
    for name in ('config.py', 'log.txt', 'metrics.jsonl', 'latest.pth', 'checkpoints/epoch_1.pth',
                 'best_toy_map_score.pth'):
        assert (wd / name).is_file(), name
    train = _records(str(wd))
    assert [r['iter'] for r in train] == [1, 2]
    for key in ('epoch', 'lr', 'loss', 'det.loss_box', 'map.loss_bce', 'time', 'data_time', 'memory_mb'):
        assert key in train[0], key
    val = _records(str(wd), 'val')
    assert val and val[0]['toy/num_samples'] == 5
    ckpt = torch.load(wd / 'latest.pth', weights_only=True)
    assert ckpt['state_dict']['img_backbone.weight'].shape[0] == 6  # --cfg-options reached the model
    assert "'embed_dims': 6" in ckpt['meta']['config'] and ckpt['meta']['iter'] == 2
    dumped = (wd / 'config.py').read_text()
    assert "'embed_dims': 6" in dumped
    proc = run_tool('test.py', wd / 'config.py', wd / 'latest.pth', '--work-dir', tmp_path / 'test')
    assert (tmp_path / 'test' / 'predictions' / 'map.npz').is_file()
    metrics = json.loads((tmp_path / 'test' / 'metrics.json').read_text())
    assert metrics['toy/num_samples'] == 5 and 0 <= metrics['toy/map_mae'] <= 1
    assert 'toy/map_score' in proc.stdout
    assert call_tool('visualize', wd / 'config.py', wd / 'latest.pth', '--samples', 0, 1,
                     '--out-dir', tmp_path / 'vis') == 0
    pngs = sorted(os.listdir(tmp_path / 'vis'))
    assert len(pngs) == 4 and all((tmp_path / 'vis' / n).stat().st_size > 5000 for n in pngs)
    capsys.readouterr()
    assert call_tool('test', cfg, wd / 'latest.pth', '--work-dir', tmp_path / 'test2') == 2
    err = capsys.readouterr().err
    assert 'shape mismatches' in err and 'img_backbone.weight: checkpoint (6, 3, 3, 3)' in err


def test_nan_guard_names_iteration_and_term_and_keeps_last_good(tmp_path, capsys):
    cfg = write_config(tmp_path, batch=2, n_train=8)
    wd = tmp_path / 'wd'
    code = call_tool('train', cfg, '--work-dir', wd, '--cfg-options', 'model.nan_at_call=3', '--amp')
    out, err = capsys.readouterr()
    assert code == 3, err
    assert 'non-finite loss at iteration 3' in err and 'det.loss_box = nan' in err
    assert 'mixed precision needs a CUDA GPU' in out  # the CPU message for --amp
    ckpt = torch.load(wd / 'latest.pth', weights_only=True)
    assert ckpt['meta']['iter'] == 2
    assert all(torch.isfinite(v).all() for v in ckpt['state_dict'].values())


def test_missing_dataset_points_to_create_data(tmp_path, capsys):
    cfg = write_config(tmp_path, extra="data['train']['data_root'] = '/nonexistent/synthetic'\n")
    assert call_tool('train', cfg, '--work-dir', tmp_path / 'wd') == 2
    assert 'tools/create_data.py' in capsys.readouterr().err


def test_ddp_two_gloo_processes_match_one_process_with_the_combined_batch(tmp_path):
    ddp_cfg = write_config(tmp_path, name='ddp.py', batch=2, n_train=8, n_val=5)
    one_cfg = write_config(tmp_path, name='one.py', batch=4, n_train=8, n_val=5)
    opts = ['--deterministic', '--cfg-options', 'model.dropout=0.0']
    cmd = [sys.executable, '-m', 'torch.distributed.run', '--standalone', '--nproc_per_node=2',
           os.path.join(ROOT, 'tools', 'train.py'), ddp_cfg, '--work-dir', str(tmp_path / 'ddp'),
           '--launcher', 'pytorch'] + opts
    proc = subprocess.run(cmd, env=env(), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    run_tool('train.py', one_cfg, '--work-dir', tmp_path / 'one', *opts)
    a, b = weights(tmp_path / 'ddp' / 'latest.pth'), weights(tmp_path / 'one' / 'latest.pth')
    assert [r['iter'] for r in _records(str(tmp_path / 'ddp'))] == [1, 2]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-4, atol=1e-5, msg=k)
    initial = torch.load(tmp_path / 'one' / 'latest.pth', weights_only=True)['meta']['iter']
    assert initial == 2
    val = _records(str(tmp_path / 'ddp'), 'val')[0]
    assert val['toy/num_samples'] == 5  # every val sample scored once across the two ranks
