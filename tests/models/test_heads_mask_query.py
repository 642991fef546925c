"""MaskQueryBEVHead and LidarMaskBEVDetector: shapes, losses on every layer, the no-NMS merge rule,
an empty scan, and a few steps that fit one scan."""
import pytest
import torch
from torch import nn

from bevstack.errors import ConfigValueError
from bevstack.models.heads.mask_query_bev_head import MaskQueryBEVHead
from bevstack.models.heads.mask_query_decoder import (centre_on_footprint, decode_attrs, encode_attrs,
                                                    folded_cross_attention, instance_set, merge_segments,
                                                    merge_segments_dense)
from bevstack.registry import DETECTORS

RANGE = (-1.6, -1.6, -0.5, 1.6, 1.6, 2.5)  # 32 x 32 cells of 0.1 m


def _detector(**head):
    torch.manual_seed(0)
    return DETECTORS.build(dict(
        type='LidarMaskBEVDetector',
        point_encoder=dict(type='AxisFusionPCCN', point_cloud_range=RANGE, voxel_size=(0.1, 0.1), z_bins=4,
                           hidden=16, out_channels=16),
        backbone=dict(type='SwinBEVBackbone', in_channels=16, embed_dim=16, depths=(2, 2, 2, 2), heads=(2, 2, 4, 4),
                      window=4, drop_path_rate=0.0),
        neck=dict(type='BEVUpsampleNeck', in_channels=(16, 32, 64, 128), out_channels=32),
        head=dict(type='MaskQueryBEVHead', num_classes=3, in_channels=32, num_queries=6, num_layers=2, heads=4,
                  point_cloud_range=RANGE, **head)))


def _batch():
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(800, 4, generator=g) * torch.tensor([1.0, 1.0, 1.0, 255.0]) + torch.tensor([-1.0, -1.0, 0, 0])
    masks = torch.zeros(2, 32, 32, dtype=torch.bool)
    masks[0, 6:16, 6:16] = True
    masks[1, 20:28, 4:10] = True
    boxes = torch.tensor([[-0.5, -0.5, 0.5, 1.0, 1.0, 1.0, 0.0], [0.8, -0.9, 0.3, 0.6, 0.8, 0.6, 0.2]])
    return dict(points=[pts], gt_masks=[masks], gt_labels=[torch.tensor([0, 2])], gt_boxes=[boxes])


def test_losses_on_every_layer_and_a_few_steps_fit_one_scan():
    det, batch = _detector().train(), _batch()
    losses = det(batch)
    assert set(losses) == {f'mask.loss_{k}{s}' for k in ('cls', 'mask', 'dice', 'reg') for s in ('', '_d0')}
    opt = torch.optim.AdamW(det.parameters(), lr=2e-3)
    first = None
    for _ in range(15):
        total = sum(det(batch).values())
        first = float(total.detach()) if first is None else first
        opt.zero_grad()
        total.backward()
        opt.step()
    with torch.no_grad():
        assert float(sum(det(batch).values())) < 0.7 * first


def test_predict_contract_and_empty_scan():
    det = _detector().eval()
    out = det({'points': [torch.zeros(0, 4), _batch()['points'][0]]}, mode='predict')
    assert len(out) == 2
    for o in out:
        k = len(o['labels'])
        assert o['masks'].shape == (k, 32, 32) and o['boxes'].shape == (k, 7) and o['panoptic'].shape == (32, 32)
        assert o['panoptic'].min() >= -1 and o['panoptic'].max() < max(k, 1)


def test_merge_keeps_argmax_cells_and_drops_mostly_covered_segments():
    probs = torch.zeros(3, 1, 10)
    probs[0, 0, 0:6] = 0.9     # the strongest
    probs[1, 0, 4:10] = 0.9    # keeps 4 of its 6 cells (< 0.8): dropped, its cells go to nobody
    probs[2, 0, 8:10] = 0.95   # wins cells 8, 9 outright
    scores = torch.tensor([[0.9, 0.6, 0.9]])
    pan, alive = merge_segments_dense(scores, torch.ones_like(scores, dtype=torch.bool), probs[None])
    assert alive[0].tolist() == [True, False, True]
    assert pan[0, 0].tolist() == [0, 0, 0, 0, 0, 0, -1, -1, 1, 1]  # indices into the survivors (query 2 is the 2nd)


def _duplicates():
    """Two queries on one 10-cell object that split it by the argmax (5 cells each), a third elsewhere."""
    probs = torch.zeros(3, 1, 16)
    probs[0, 0, 0:5], probs[0, 0, 5:10] = 0.9, 0.6   # score x prob 0.81 / 0.54: wins cells 0-4
    probs[1, 0, 0:5], probs[1, 0, 5:10] = 0.6, 0.95  # 0.48 / 0.76: wins cells 5-9
    probs[2, 0, 12:16] = 0.9
    scores = torch.tensor([[0.9, 0.8, 0.7]])  # score x mean mask probability: 0.675, 0.62, 0.63
    return scores, torch.ones_like(scores, dtype=torch.bool), probs[None]


def test_one_pass_loses_an_object_two_duplicates_split_and_the_rounds_keep_the_better():
    scores, keep, probs = _duplicates()
    _, alive = merge_segments(scores, keep, probs, rounds=0)  # Mask2Former: both keep 5 / 10 < 0.8
    assert alive[0].tolist() == [False, False, True]
    pan, alive = merge_segments(scores, keep, probs, rounds=3)
    assert alive[0].tolist() == [True, False, True]  # query 0 ranks above query 1 and takes the whole object
    assert pan[0, 0].tolist() == [0] * 10 + [-1, -1] + [1] * 4


def test_the_rounds_still_drop_a_query_a_survivor_covers():
    probs = torch.zeros(2, 1, 10)
    probs[0, 0, 0:6], probs[1, 0, 4:10] = 0.9, 0.9  # query 1 keeps 4 of its 6 cells: no failing rival to outlast
    scores = torch.tensor([[0.9, 0.6]])
    keep = torch.ones_like(scores, dtype=torch.bool)
    for rounds in (0, 3):
        pan, alive = merge_segments(scores, keep, probs[None], rounds=rounds)
        assert alive[0].tolist() == [True, False] and pan[0, 0].tolist() == [0] * 6 + [-1] * 4


def test_a_traced_merge_runs_every_round_and_equals_eager_on_other_inputs():
    g = torch.Generator().manual_seed(1)

    def draw():
        return torch.rand(2, 8, generator=g), torch.rand(2, 8, 6, 6, generator=g)

    def merge(scores, probs):
        return merge_segments(scores, scores > 0.2, probs, 0.6, rounds=4)

    traced = torch.jit.trace(merge, draw(), check_trace=False)
    changed = 0
    for _ in range(5):
        scores, probs = draw()
        (pan, alive), (ref_pan, ref_alive) = traced(scores, probs), merge(scores, probs)
        assert torch.equal(alive, ref_alive) and torch.equal(pan, ref_pan)
        changed += int(not torch.equal(alive, merge_segments(scores, scores > 0.2, probs, 0.6, rounds=0)[1]))
    assert changed  # the rounds changed the outcome on some draws


def test_attribute_code_round_trip():
    boxes = torch.tensor([[1.0, -2.0, 0.4, 0.5, 1.5, 0.8, 2.5], [0.0, 0.0, 1.0, 2.0, 0.3, 1.0, -3.0]])
    torch.testing.assert_close(decode_attrs(encode_attrs(boxes, RANGE), RANGE), boxes)


def test_attribute_code_normalises_centres_to_the_bev_range():
    # DETR's normalised centres: the range's corners are 0 and 1, so metres do not outweigh the mask terms
    boxes = torch.tensor([[-1.6, -1.6, -0.5, 1.0, 2.0, 3.0, 0.0], [1.6, 0.0, 2.5, 1.0, 1.0, 1.0, 0.0]])
    code = encode_attrs(boxes, RANGE)
    torch.testing.assert_close(code[:, 3:6], torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.5, 1.0]]))
    torch.testing.assert_close(code[0, :3], torch.tensor([2.0, 1.0, 3.0]).log())  # log l, log w, log h


def test_predicted_centres_lie_in_the_range_and_the_regression_loss_is_a_mean():
    det, batch = _detector().eval(), _batch()
    with torch.no_grad():
        outs = det.head(det.extract_bev(batch))
        centre = outs[-1]['attrs'][..., 3:6]
        assert (centre > 0).all() and (centre < 1).all()
        # a far-off box moves the L1 by its normalised, attribute-averaged error, not by metres summed
        losses = det(batch, mode='loss')
    assert float(losses['mask.loss_reg']) < 5.0 * 3  # weight 5 x a mean L1 that is O(1)


def test_head_needs_the_point_cloud_range():
    with pytest.raises(ConfigValueError, match='point_cloud_range'):
        MaskQueryBEVHead(num_classes=3, in_channels=32, num_queries=6, num_layers=2, heads=4)


def test_quantify_query_self_attention_trains_and_is_equivariant_to_query_order():
    det, batch = _detector(self_attn='quantify').train(), _batch()
    layer = det.head.layers[0]
    assert type(layer.self_attn).__name__ == 'QuantifyAttention'
    losses = det(batch)
    sum(losses.values()).backward()
    assert layer.self_attn.temperature.grad.abs().sum() > 0 and layer.self_attn.q_proj.weight.grad.abs().sum() > 0
    layer.eval()
    torch.manual_seed(0)
    q, qpos, mem, pos = torch.randn(1, 6, 32), torch.randn(1, 6, 32), torch.randn(1, 32, 16), torch.randn(1, 32, 16)
    perm = torch.randperm(6)
    out = layer(q, qpos, mem + pos, mem)
    assert torch.allclose(layer(q[:, perm], qpos[:, perm], mem + pos, mem), out[:, perm], atol=1e-5)
    with pytest.raises(Exception, match=r"self_attn=.linear..*model.head.self_attn"):
        _detector(self_attn='linear')


def test_folded_cross_attention_equals_multihead_attention_with_its_weights():
    torch.manual_seed(0)
    attn = nn.MultiheadAttention(32, 4, batch_first=True)
    nn.init.normal_(attn.in_proj_bias)  # PyTorch starts the biases at 0: make the key / value bias count
    nn.init.normal_(attn.out_proj.bias)
    q, key, value = torch.randn(2, 6, 32), torch.randn(2, 32, 50), torch.randn(2, 32, 50)
    ref = attn(q, key.transpose(1, 2), value.transpose(1, 2), need_weights=False)[0]
    assert torch.allclose(folded_cross_attention(attn, q, key, value), ref, atol=1e-5)


def test_box_centres_sit_on_their_mask_and_keep_the_regressed_one_without_cells():
    probs = torch.zeros(1, 2, 4, 8)  # +-2 m in x over 4 rows (1 m cells), +-2 m in y over 8 columns (0.5 m)
    probs[0, 0, 1:3, 6] = 0.9  # rows 1-2 (x -0.5 .. 0.5 m centres), column 6 (y 1.25 m)
    probs[0, 1] = 0.4  # no cell above 0.5
    boxes = torch.tensor([[[9.0, 9.0, 0.5, 1, 1, 1, 0.3], [-1.0, 1.5, 0.2, 1, 1, 1, 0.0]]])
    out = centre_on_footprint(boxes, probs, (-2, -2, 0, 2, 2, 1))
    torch.testing.assert_close(out[0, 0], torch.tensor([0.0, 1.25, 0.5, 1, 1, 1, 0.3]))
    torch.testing.assert_close(out[0, 1], boxes[0, 1])


def test_instance_set_scores_every_query_by_class_times_mask_probability():
    probs = torch.zeros(3, 4, 4)
    probs[0, :2, :2] = 0.9  # mean 0.9 inside its mask
    probs[1] = 0.2  # an empty mask: no instance
    probs[2, 0, 0], probs[2, 1, 1] = 0.6, 0.8
    inst = instance_set(torch.tensor([0.4, 0.9, 0.0]), torch.tensor([1, 0, 2]), probs)
    assert len(inst['inst_labels']) == 1  # query 1 has no mask, query 2 scores 0 (a scan without points)
    assert inst['inst_labels'].tolist() == [1] and inst['inst_scores'].tolist() == pytest.approx([0.4 * 0.9])
    assert torch.equal(inst['inst_masks'][0], probs[0] > 0.5)
    det = _detector().eval()
    out = det({'points': [_batch()['points'][0]]}, mode='predict')[0]
    assert out['inst_masks'].shape[1:] == (32, 32) and len(out['inst_scores']) >= len(out['scores'])
    assert ((out['inst_scores'] > 0) & (out['inst_scores'] <= 1)).all()
