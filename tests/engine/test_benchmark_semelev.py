"""tools/benchmark.py CONFIG --compare CONFIG_DENSE on a CoarseFineBEVDetector config: the issue-24 keys
for both configs and their ratios, measured (tiny grid and images so it runs in seconds)."""
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = f"""_base_ = ['{ROOT}/configs/semelev/pointbev_semelev_r18_synthetic_tiny.py']
bev_size = (40, 40)
model = dict(sampler=dict(n_coarse=200, n_fine=200, n_anchor=5, fine_patch_size=3, coarse_mode='{{mode}}'),
             pulling=dict(n_heights=2), bev_backbone=dict(channels=(8, 8, 8), out_channels=8),
             heads=dict(sem=dict(in_channels=8, mid_channels=8), elev=dict(in_channels=8, mid_channels=8)))
"""
KEYS = ('view_transform_peak_mem_mb', 'view_transform_ms_median', 'train_step_ms_median', 'train_peak_mem_mb',
        'latency_ms_median', 'peak_mem_mb', 'params_m')


def test_compare_reports_both_configs_with_the_issue_keys(tmp_path):
    paths = {}
    for mode in ('rnd_pillars', 'dense'):
        paths[mode] = tmp_path / f'tiny_{mode}.py'
        paths[mode].write_text(TINY.format(mode=mode))
    proc = subprocess.run([sys.executable, 'tools/benchmark.py', str(paths['rnd_pillars']), '--compare',
                           str(paths['dense']), '--rounds', '1', '--samples', '1', '--img-size', '32', '48',
                           '--threads', '1'], cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=ROOT))
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    for res in (result, result['compare']):
        assert all(res[k] >= 0 for k in KEYS) and res['train_step_ms_median'] > 0
    assert result['compare']['config'] == str(paths['dense'])
    assert result['params_m'] == result['compare']['params_m']  # the twins differ in sampling only
    assert result['ratios']['train_step_ms_median'] == round(
        result['train_step_ms_median'] / result['compare']['train_step_ms_median'], 4)
