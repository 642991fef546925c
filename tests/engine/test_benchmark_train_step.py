"""tools/benchmark_train_step.py: both variants really train (the variant's override reaches its model)
and the JSON line reports per-variant seconds per iteration and their ratio."""
import importlib.util
import json
import os

import pytest

from engine_helpers import ROOT

SPEC = importlib.util.spec_from_file_location('train_step_tool', os.path.join(ROOT, 'tools', 'benchmark_train_step.py'))
tool = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(tool)
CONFIG = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny.py')


def test_train_step_benchmark_alternates_base_and_variant(synthetic_root, synthetic_info_path, capsys, monkeypatch):
    built = []
    real_build = tool.MODELS.build
    monkeypatch.setattr(tool.MODELS, 'build', lambda cfg: built.append(cfg.get('img_precision')) or real_build(cfg))
    opts = ['data.samples_per_gpu=1', f'data.train.data_root={synthetic_root}',
            f'data.train.info_path={synthetic_info_path}', 'data.train.pipeline.1.final_size=(64,112)',
            'model.bev_encoder.bev_h=20', 'model.bev_encoder.bev_w=20', 'model.heads.det.max_num=10']
    result = tool.main([CONFIG, '--variant', 'model.img_precision=fp32', '--iters', '1', '--rounds', '2',
                        '--cfg-options', *opts])
    assert built == ['bf16', 'fp32', 'bf16', 'fp32']  # alternating, the override reaches the variant
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line == result and line['iters_timed'] == 2 and line['batch'] == 1
    assert all(v > 0 for v in line['s_per_iter_median'].values())
    assert line['ratio_variant_over_base'] == pytest.approx(
        line['s_per_iter_median']['variant'] / line['s_per_iter_median']['base'], rel=1e-3)
