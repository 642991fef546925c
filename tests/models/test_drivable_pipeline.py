"""The drivable pipeline benchmark's stages and keys, and the poly lr schedule (issue 25 s. 3, 5)."""
import pytest
import torch

import bevstack.models  # noqa: F401
from bevstack.benchmarks.drivable_pipeline import run_pipeline_benchmark
from bevstack.engine.schedulers import build_scheduler
from bevstack.registry import MODELS


def test_pipeline_benchmark_reports_every_stage_on_a_rendered_pair():
    model = MODELS.build(dict(type='ImageSegmentor', backbone=dict(type='MixVisionTransformer', arch='b0'),
                              decode_head=dict(type='SegFormerHead', in_channels=[32, 64, 160, 256]),
                              rejection=dict(type='DepthPlaneRejection', n_points=50)))
    out = run_pipeline_benchmark(model, (128, 96), samples=1, warmup=0,
                                 stereo_cfg=dict(num_disparities=16))
    for key in ('seg_ms_median', 'stereo_ms_median', 'rejection_ms_median', 'contour_ms_median', 'peak_rss_mb'):
        assert out[key] > 0, key
    assert out['input_wh'] == [128, 96] and out['labels_from'] == 'gt' and out['plane_found']


def test_poly_schedule_warms_up_then_decays_linearly():
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    sched = build_scheduler(opt, dict(policy='poly', power=1.0, warmup_iters=10, warmup_ratio=0.1), 100)
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]['lr'])
        sched.step()
    assert lrs[0] == pytest.approx(0.1 * 1.0, rel=0.2) and max(lrs) <= 1.0
    assert lrs[50] == pytest.approx(0.5, abs=0.02) and lrs[99] == pytest.approx(0.01, abs=0.02)
