"""tools/compare_test_outputs.py: the before/after check of a redesign (docs/temporal.md) passes on
equal outputs and fails on a metric or a prediction that moved."""
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), '..', '..', 'tools'))
import compare_test_outputs as cmp  # noqa: E402


def _write(root, minade=1.25, traj=0.0):
    os.makedirs(os.path.join(root, 'predictions'))
    with open(os.path.join(root, 'metrics.json'), 'w') as f:
        json.dump({'motion/minADE': minade, 'det/AAE/barrier': None}, f)
    np.savez(os.path.join(root, 'predictions', 'motion.npz'), trajs=np.full((2, 6, 12, 2), traj, np.float32))
    with open(os.path.join(root, 'predictions', 'det_results.json'), 'w') as f:
        json.dump({'results': {}}, f)
    return str(root)


def test_equal_outputs_pass_and_a_moved_metric_or_prediction_fails(tmp_path, capsys):
    a = _write(tmp_path / 'a')
    assert cmp.main([a, _write(tmp_path / 'b')]) == 0
    assert '2 keys, max abs difference 0' in capsys.readouterr().out
    assert cmp.main([a, _write(tmp_path / 'c', minade=1.25 + 1e-5)]) == 1
    assert cmp.main([a, _write(tmp_path / 'd', traj=1e-3)]) == 1
    assert cmp.main([a, _write(tmp_path / 'e', traj=1e-7)]) == 0  # within --tol
