"""tools/gpu_check.sh --dry-run: the GPU check's code paths on CPU at tiny sizes, one JSON line."""
import json
import os
import subprocess
import sys

from deploy_helpers import ROOT


def test_gpu_check_dry_run_prints_one_json_line():
    env = dict(os.environ, PYTHON=sys.executable, OMP_NUM_THREADS='2')
    # the cli section (tools/train.py + tools/test.py) is covered by tests/engine/test_engine_real_tiny.py
    proc = subprocess.run([os.path.join(ROOT, 'tools', 'gpu_check.sh'), '--dry-run', '--skip', 'cli'], env=env,
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result['dry_run'] is True and result['device'] == 'cpu'
    inference = result['r50_inference']
    assert inference['fp32']['fps'] > 0 and inference['amp']['fps'] > 0
    assert result['r50_train_step']['step_s_median'] > 0
    assert result['tiny_compile']['compiled_ms'] > 0 and result['cli'] == 'skipped (--skip)'
    indoor = result['indoorbev_latency']  # issue 26's GPU floor, here the tiny config on CPU
    assert indoor['total_ms_median'] > 0 and indoor['deploy_total_ms_median'] > 0 and indoor['grid'] == [128, 128]
    assert indoor['target_ms'] == 100.0 and indoor['target_key'] == 'deploy_total_ms_median'
    assert result['semelev_r50_inference']['predict_ms_median'] > 0


def test_gpu_check_without_a_gpu_says_to_dry_run():
    import pytest
    import torch
    if torch.cuda.is_available():
        pytest.skip('a CUDA device is present: the full GPU check would start instead of refusing')
    proc = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'gpu_check.py')], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and '--dry-run' in proc.stderr
