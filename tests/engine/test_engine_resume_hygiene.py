"""A killed run leaves nothing stale: temp checkpoints, lost metrics records, a half epoch named as done."""
import json
import os
import signal
import subprocess
import sys

import torch

from engine_helpers import call_tool, write_config


def _iters(work_dir):
    with open(os.path.join(work_dir, 'metrics.jsonl')) as f:
        return [json.loads(line)['iter'] for line in f if '"mode": "train"' in line]


def _dead_pid():
    proc = subprocess.Popen([sys.executable, '-c', 'pass'])
    proc.wait()
    return proc.pid


def test_resume_removes_dead_writers_temp_files_and_keeps_live_ones(tmp_path):
    cfg = write_config(tmp_path, n_train=4, batch=2)
    wd = tmp_path / 'wd'
    assert call_tool('train', cfg, '--work-dir', wd) == 0
    stale = [wd / f'latest.pth.tmp.{_dead_pid()}', wd / 'checkpoints' / f'epoch_1.pth.tmp.{_dead_pid()}']
    live = wd / f'latest.pth.tmp.{os.getppid()}'  # pytest's parent: a process that runs
    for path in stale + [live]:
        path.write_bytes(b'x' * 1000)
    assert call_tool('train', cfg, '--work-dir', wd, '--resume', 'auto') == 0
    assert not any(p.exists() for p in stale) and live.exists()
    assert 'removed ' in (wd / 'log.txt').read_text()


def test_resume_truncates_metrics_past_the_resumed_iteration(tmp_path):
    kw = dict(n_train=8, batch=2, epochs=2, iter_interval=2)
    short = write_config(tmp_path, name='short.py', extra="runner['max_iters'] = 2\n", **kw)
    cfg = write_config(tmp_path, **kw)
    wd = tmp_path / 'wd'
    assert call_tool('train', short, '--work-dir', wd) == 0
    with open(wd / 'metrics.jsonl', 'a') as f:  # the lost timeline of a run killed after iteration 2
        f.write(json.dumps(dict(mode='train', iter=3, loss=1.0)) + '\n')
        f.write('{"mode": "train", "iter": 4, "lo')  # torn by the kill
    assert call_tool('train', cfg, '--work-dir', wd, '--resume', 'auto') == 0
    assert _iters(wd) == list(range(1, 9))


def test_max_iters_inside_an_epoch_writes_iter_n_not_epoch_n_and_resumes_exactly(tmp_path):
    short = write_config(tmp_path, name='short.py', n_train=8, batch=2,  # 4 iterations per epoch
                         extra="runner['max_iters'] = 3\n")
    cfg = write_config(tmp_path, n_train=8, batch=2)
    wd = tmp_path / 'wd'
    assert call_tool('train', short, '--work-dir', wd) == 0
    assert sorted(os.listdir(wd / 'checkpoints')) == ['iter_3.pth']
    meta = torch.load(wd / 'latest.pth', weights_only=True)['meta']
    assert (meta['epoch'], meta['iter'], meta['inner_iter']) == (0, 3, 3)
    assert call_tool('train', cfg, '--work-dir', wd, '--resume', 'auto') == 0
    assert sorted(os.listdir(wd / 'checkpoints')) == ['epoch_1.pth', 'iter_3.pth']
    assert torch.load(wd / 'latest.pth', weights_only=True)['meta']['iter'] == 4


def test_the_stop_message_says_what_happens(tmp_path):
    from bevstack.config import Config
    from bevstack.engine import Runner
    cfg = Config.fromfile(write_config(tmp_path))
    runner = Runner(cfg, str(tmp_path / 'wd'))
    previous = runner._install_signal_handlers()
    try:
        signal.raise_signal(signal.SIGTERM)
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
    runner.log.close()
    text = (tmp_path / 'wd' / 'log.txt').read_text()
    assert 'SIGTERM received' in text and 'exiting with code 130' in text and 'Ctrl-C again' not in text
