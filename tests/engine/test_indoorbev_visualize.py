"""tools/visualize.py on an IndoorBEV config (issue 26): GT vs predicted BEV footprint masks as PNG, and the
panel's cell-wise comparison colours."""
import os

import numpy as np

from bevstack.postprocess.indoorbev_panels import (BOTH_RGB, GT_ONLY_RGB, PRED_ONLY_RGB, compare_rgb,
                                                   draw_indoorbev)
from engine_helpers import ROOT, call_tool

CONFIG = os.path.join(ROOT, 'configs', 'indoorbev', 'indoorbev_tiny_synthetic.py')
PR = (-3.2, -3.2, -0.35, 3.2, 3.2, 2.0)


def _count(img, rgb, tol=0.02):
    return int((np.abs(img[..., :3] - np.asarray(rgb)) < tol).all(-1).sum())


def _has_colour(img, rgb, floor=500):  # more pixels than the legend's patches
    return _count(img, rgb) > floor


def test_compare_panel_colours_each_kind_of_cell():
    gt = np.array([[1, 1, 0, 0]], bool)
    pred = np.array([[0, 1, 1, 0]], bool)
    rgb = compare_rgb(gt, pred)
    np.testing.assert_allclose(rgb[0], [GT_ONLY_RGB, BOTH_RGB, PRED_ONLY_RGB, (1, 1, 1)])


def test_draw_indoorbev_from_masks_and_from_an_empty_prediction(tmp_path):
    import matplotlib.image as mpimg
    gt = np.zeros((2, 128, 128), bool)
    gt[0, 10:40, 10:40] = gt[1, 80:100, 60:90] = True
    pred_masks = np.zeros((1, 128, 128), bool)
    pred_masks[0, 20:50, 20:50] = True
    boxes = np.array([[-2.05, -2.05, 0.5, 1.5, 1.5, 1, 0, 0, 0], [1.3, 0.55, 0.5, 1.5, 1, 1, 0, 0, 0]])
    path = draw_indoorbev(np.random.rand(100, 4), gt, np.array([2, 3]), boxes,
                          dict(masks=pred_masks, scores=np.array([0.9]), labels=np.array([2])),
                          str(tmp_path / 'a.png'), PR, classes=('wall', 'door', 'table', 'chair'))
    img = mpimg.imread(path)
    assert all(_has_colour(img, c) for c in (BOTH_RGB, GT_ONLY_RGB, PRED_ONLY_RGB))
    empty = draw_indoorbev(np.zeros((0, 4)), gt[:0], np.zeros(0), np.zeros((0, 9)),
                           dict(panoptic=np.full((128, 128), -1), labels=np.zeros(0)), str(tmp_path / 'b.png'), PR)
    img = mpimg.imread(empty)
    assert not any(_has_colour(img, c) for c in (BOTH_RGB, GT_ONLY_RGB, PRED_ONLY_RGB))
    assert all(_count(img, c) > 0 for c in (BOTH_RGB, GT_ONLY_RGB, PRED_ONLY_RGB))  # the legend


def test_visualize_tool_draws_footprints_of_an_indoorbev_config(indoor_world, tmp_path):
    import matplotlib.image as mpimg
    from bevstack.cli import load_config
    from bevstack.engine import build_model
    from bevstack.engine.build import register_builtins
    from bevstack.engine.checkpoint import save_checkpoint
    register_builtins()
    model = build_model(load_config(CONFIG).model)
    ckpt = tmp_path / 'model.pth'
    save_checkpoint({'state_dict': model.state_dict()}, str(ckpt))
    out = tmp_path / 'vis'
    assert call_tool('visualize', CONFIG, ckpt, '--samples', '0', '1', '--out-dir', out, '--cfg-options',
                     f'data_root={indoor_world}', 'model.head.score_threshold=0.0') == 0
    pngs = sorted(p for p in os.listdir(out) if p.endswith('_footprints.png'))
    assert len(pngs) == 2
    img = mpimg.imread(str(out / pngs[0]))
    assert _has_colour(img, BOTH_RGB) or _has_colour(img, GT_ONLY_RGB)  # the GT footprints are drawn
