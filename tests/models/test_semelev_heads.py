"""BEVUNet, SemanticBEVHead, ElevationBinHead, SemanticElevationMetric (issue 24 sections 3, 5, 8)."""
import numpy as np
import pytest
import torch

from bevstack.evaluation import SemanticElevationMetric
import bevstack.models.backbones  # noqa: F401  (registers BEVUNet)
import bevstack.models.heads  # noqa: F401  (registers the heads)
from bevstack.registry import BACKBONES, HEADS


def test_unet_keeps_the_grid_size():
    net = BACKBONES.build(dict(type='BEVUNet', in_channels=8, channels=(8, 16, 32), out_channels=12))
    assert net(torch.randn(2, 8, 25, 30)).shape == (2, 12, 25, 30)


def _batch(b=2, h=6, w=7):
    g = torch.Generator().manual_seed(0)
    sem = torch.randint(0, 5, (b, h, w), generator=g)
    sem[0, 0, 0] = 255
    elev = torch.rand(b, h, w, generator=g) * 2 - 1
    elev[1, 2, 3] = float('nan')
    return dict(gt_sem=sem, gt_elev=elev)


@pytest.mark.parametrize('cfg', [dict(type='SemanticBEVHead', in_channels=4, mid_channels=8, class_weights=[1, 2, 1, 1, 3]),
                                 dict(type='ElevationBinHead', in_channels=4, mid_channels=8)])
def test_gt_changed_at_an_unsampled_cell_leaves_the_loss_unchanged(cfg):
    torch.manual_seed(0)
    head = HEADS.build(cfg).eval()
    bev, batch = torch.randn(2, 4, 6, 7), _batch()
    mask = torch.zeros(2, 6, 7, dtype=torch.bool)
    mask[:, 1:4, 2:6] = True
    key = 'loss_sem' if 'Semantic' in cfg['type'] else 'loss_elev'
    before = head.loss(bev, batch, dict(loss_mask=mask))[key]
    batch['gt_sem'][0, 5, 6], batch['gt_elev'][0, 5, 6] = (batch['gt_sem'][0, 5, 6] + 1) % 5, 2.5
    assert torch.equal(head.loss(bev, batch, dict(loss_mask=mask))[key], before)
    batch['gt_sem'][0, 2, 3], batch['gt_elev'][0, 2, 3] = (batch['gt_sem'][0, 2, 3] + 1) % 5, 2.5
    assert not torch.equal(head.loss(bev, batch, dict(loss_mask=mask))[key], before)
    before.backward()


def test_elevation_bins_clamp_and_count_and_an_oracle_is_within_half_a_bin():
    head = HEADS.build(dict(type='ElevationBinHead', in_channels=4))
    assert head.n_bins == 30 and head.width == pytest.approx(0.2)
    elev = torch.tensor([[[-3.5, -3.0, 0.05], [2.99, 3.0, float('nan')]]])
    idx, n = head.bin_targets(elev)
    assert idx.tolist() == [[[0, 0, 15], [29, 29, 255]]] and n == 2
    gt = torch.rand(1, 5, 5) * 6 - 3
    oracle = torch.nn.functional.one_hot(head.bin_targets(gt)[0], 30).permute(0, 3, 1, 2).float() * 10
    assert (head.decode(oracle) - gt).abs().max() <= 0.1 + 1e-6
    head.expectation = True
    assert (head.decode(oracle) - gt).abs().max() <= 0.1 + 1e-3
    out = head.loss(torch.randn(1, 4, 2, 3), dict(gt_elev=elev))
    assert out['n_clamped'] == 2 and torch.isfinite(out['loss_elev'])


def test_metric_on_a_hand_computed_confusion():
    metric = SemanticElevationMetric(num_classes=3)
    gt = np.array([[0, 0, 1, 1, 2, 255]])
    pred = np.array([[0, 1, 1, 1, 0, 2]])
    gt_elev = np.array([[0.0, 1.0, np.nan, 2.0, 0.5, 0.0]])
    pe = np.array([[0.5, 1.0, 9.0, 1.0, 0.5, 0.0]])
    batch = dict(gt_sem=[gt, gt], gt_elev=[gt_elev, gt_elev], metas=[dict(in_train=True), dict(in_train=False)])
    metric.process(batch, [dict(sem_labels=pred, elev=pe), dict(sem_labels=gt.clip(0, 2), elev=gt_elev)])
    out = metric.compute()
    # IoU = 1/3, 2/3, 0 -> mIoU 1/3; FWIoU = (2/3 + 4/3 + 0) / 5
    assert out['semelev/mIoU_in'] == pytest.approx(1 / 3) and out['semelev/FWIoU_in'] == pytest.approx(0.4)
    assert out['semelev/MAE_in'] == pytest.approx(1.5 / 5)  # the NaN cell is ignored
    assert out['semelev/mIoU_out'] == pytest.approx(1.0) and out['semelev/MAE_out'] == 0.0
    assert out['semelev/frames_in'] == out['semelev/frames_out'] == 1
    with pytest.raises(KeyError, match='in_train'):
        metric.process(dict(gt_sem=[gt], gt_elev=[gt_elev], metas=[{}]), [dict(sem_labels=pred, elev=pe)])


def test_leaderboard_prints_the_seed_table_two_rows():
    from bevstack.evaluation import format_leaderboard
    text = format_leaderboard({'semelev/frames_in': 8.0, 'semelev/mIoU_in': 0.3, 'semelev/FWIoU_in': 0.6,
                               'semelev/MAE_in': 0.25, 'semelev/frames_out': 4.0, 'semelev/mIoU_out': 0.15})
    assert 'Table II' in text and 'not in train' in text and '0.3000' in text and '   n/a' in text


def test_elevation_decodes_argmax_expectation_and_the_mae_optimal_median():
    head = HEADS.build(dict(type='ElevationBinHead', in_channels=4, z_range=(-1.0, 1.0), n_bins=4))  # centres -.75 -.25 .25 .75
    probs = torch.tensor([0.4, 0.05, 0.15, 0.4]).view(1, 4, 1, 1)  # argmax: the first 0.4; CDF reaches 1/2 in bin 2
    logits = probs.log()
    assert head.decode_mode == 'argmax' and head.decode(logits).item() == pytest.approx(-0.75)
    head.decode_mode = 'median'
    assert head.decode(logits).item() == pytest.approx(0.25)
    # the median minimises the expected absolute error over the bin centres (brute force)
    cands = head.centres
    risk = (probs.view(4, 1) * (head.centres.view(4, 1) - cands.view(1, 4)).abs()).sum(0)
    assert head.decode(logits).item() == pytest.approx(cands[risk.argmin()].item())
    head.expectation = True
    assert head.decode_mode == 'expectation'
    assert head.decode(logits).item() == pytest.approx(float((probs.flatten() * head.centres).sum()), abs=1e-6)
    assert HEADS.build(dict(type='ElevationBinHead', in_channels=4, expectation=True)).decode_mode == 'expectation'
    with pytest.raises(ValueError, match="decode='mean'"):
        HEADS.get('ElevationBinHead')(in_channels=4, decode='mean')


def test_the_quantile_decode_reads_the_bin_where_the_cdf_reaches_q():
    head = HEADS.build(dict(type='ElevationBinHead', in_channels=4, z_range=(-1.0, 1.0), n_bins=4, decode='quantile',
                            quantile=0.35))  # centres -.75 -.25 .25 .75
    probs = torch.tensor([[0.3, 0.1, 0.2, 0.4], [0.4, 0.05, 0.15, 0.4]]).T.reshape(1, 4, 1, 2)  # CDFs .3 .4 .6 1; .4 ..
    assert head.decode(probs.log()).flatten().tolist() == pytest.approx([-0.25, -0.75])
    head.quantile = 0.5  # the median's bins
    median = HEADS.build(dict(type='ElevationBinHead', in_channels=4, z_range=(-1.0, 1.0), n_bins=4, decode='median'))
    assert torch.equal(head.decode(probs.log()), median.decode(probs.log()))
    for bad in (0.0, 1.0):
        with pytest.raises(ValueError, match=r'quantile=.* must lie in \(0, 1\) \(model.heads.elev.quantile\)'):
            HEADS.get('ElevationBinHead')(in_channels=4, decode='quantile', quantile=bad)


def test_the_configs_bins_put_the_rigs_floor_on_a_bin_centre():
    """The robot rig's camera is 0.6 m up (core.rig.robot_rig), so the floor label is -0.6 m; the
    configs' bins must decode it (and its depth noise) exactly, unlike [-3, 3) / 30 bins (0.1 m off)."""
    from bevstack.cli import load_config
    from bevstack.datasets.synthetic.core.rig import ROBOT_CAMERA_HEIGHT
    f = -ROBOT_CAMERA_HEIGHT
    for path in ('configs/semelev/pointbev_semelev_r18_synthetic_tiny.py', 'configs/semelev/pointbev_semelev_r50_robot.py',
                 'configs/semelev/quantify_semelev_r18_synthetic_tiny.py'):
        cfg = dict(load_config(path).model.heads.elev)
        cfg['in_channels'] = 4
        head = HEADS.build(cfg)
        floor = torch.tensor([f, f + 1e-4, f - 4e-4, f + 0.02]).view(1, 1, 4)
        oracle = 50.0 * torch.nn.functional.one_hot(head.bin_targets(floor)[0], head.n_bins).permute(0, 3, 1, 2).float()
        assert torch.allclose(head.decode(oracle), torch.full_like(floor, f), atol=1e-5), path
    old = HEADS.build(dict(type='ElevationBinHead', in_channels=4))
    oracle = torch.nn.functional.one_hot(old.bin_targets(torch.tensor([[[f + 1e-4]]]))[0], 30).permute(0, 3, 1, 2).float()
    assert old.decode(oracle).item() == pytest.approx(f + 0.1)  # the edge the configs avoid
