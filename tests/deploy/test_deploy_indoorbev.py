"""IndoorBEV (LidarMaskBEVDetector) export: the fixed-capacity encoder and dense merge equal eager, the ONNX
graph under onnxruntime equals eager (head tensors 1e-4, the same kept segments and panoptic map), BEVMaskMetric
scores both alike, an empty scan, a scan over N_max (crop with a warning / error), bad opset and shapes."""
import sys
import os
import warnings

import pytest
import torch

pytest.importorskip('onnxruntime')
pytest.importorskip('onnx')

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from models.test_heads_mask_query import _batch, _detector  # noqa: E402  (the tests' 32 x 32 model)

from bevstack.deploy import ExportError, IndoorBEVOnnxPredictor, export_model, open_predictor  # noqa: E402
from bevstack.deploy.indoorbev_export import POINT_OUTPUTS, point_sample  # noqa: E402
from bevstack.deploy.indoorbev_predictor import (PointCapacityError, PointCapacityWarning, pad_scans,  # noqa: E402
                                                split_mask_outputs)
from bevstack.deploy.manifest import ManifestError  # noqa: E402
from bevstack.evaluation import BEVMaskMetric  # noqa: E402
from bevstack.models.heads.mask_query_decoder import merge_segments_dense  # noqa: E402

N_MAX = 1024


def _scan(seed: int = 2) -> torch.Tensor:
    """Three blobs and scattered points in the 32 x 32 range, 50 above it (1050 rows, <= 1000 in range)."""
    g = torch.Generator().manual_seed(seed)

    def blob(c, n, s):
        return torch.cat([torch.tensor(c) + torch.randn(n, 3, generator=g) * s, torch.rand(n, 1, generator=g) * 255], 1)
    spread = torch.rand(200, 4, generator=g) * torch.tensor([3.2, 3.2, 3.0, 255]) - torch.tensor([1.6, 1.6, 0.5, 0])
    above = spread[:50] + torch.tensor([0.0, 0.0, 3.0, 0.0])
    return torch.cat([blob([-0.8, -0.6, 0.5], 300, 0.2), blob([0.7, 0.5, 1.0], 300, 0.3),
                      blob([0.2, -1.0, 0.3], 200, 0.15), spread, above])


def _model():
    det = _detector().eval()
    # random weights score ~1 / 4: a lower threshold and overlap rule keep 3 of the 6 queries on _scan()
    det.head.score_threshold, det.head.overlap_threshold = 0.3, 0.2
    det.head.min_piece_area = 0.03  # segments split into pieces of >= 3 cells, after the graph (split_decoded)
    return det


@pytest.fixture(scope='module')
def exported(tmp_path_factory):
    det = _model()
    out = tmp_path_factory.mktemp('indoorbev_onnx')
    manifest = export_model(det, point_sample(det, 1, N_MAX), str(out), extra=dict(random_weights_seed=0))
    return det, str(out / 'model.onnx'), manifest


def _merge_by_cells(scores, keep, probs, overlap):
    """Mask2Former's merge for one scan, cell by cell (the reference of the batched rule)."""
    q, h, w = probs.shape
    owner = torch.full((h, w), -1, dtype=torch.long)
    for r in range(h):
        for c in range(w):
            if any(keep[k] and probs[k, r, c] > 0.5 for k in range(q)):
                owner[r, c] = max((k for k in range(q) if keep[k]), key=lambda k: (scores[k] * probs[k, r, c], -k))
    alive = torch.zeros(q, dtype=torch.bool)
    for k in range(q):
        own = int((probs[k] > 0.5).sum())
        inside = int(((owner == k) & (probs[k] > 0.5)).sum())
        alive[k] = bool(keep[k]) and own > 0 and bool((owner == k).any()) and inside >= overlap * own
    rank = torch.cumsum(alive.long(), 0) - 1
    pan = torch.where((owner >= 0) & alive[owner.clamp_min(0)], rank[owner.clamp_min(0)], torch.full_like(owner, -1))
    return pan, alive


def test_padded_encoder_equals_eager_and_the_dense_merge_the_cell_rule():
    det, scan = _model(), _scan()
    padded = torch.zeros(2, 1200, 4)
    padded[0, :1050] = scan
    padded[0, 1050:] = 0.1  # junk after the count: ignored
    ref = det.point_encoder([scan, torch.zeros(0, 4)])
    bev, in_range = det.point_encoder.forward_padded(padded, torch.tensor([1050, 0]))
    assert torch.allclose(bev, ref, atol=1e-6) and in_range.tolist() == [True, False]
    g = torch.Generator().manual_seed(0)
    scores, probs = torch.rand(2, 7, generator=g), torch.rand(2, 7, 8, 8, generator=g)
    keep = scores > 0.3
    pan, alive = merge_segments_dense(scores, keep, probs, 0.5)
    for i in range(2):
        ref_pan, ref_alive = _merge_by_cells(scores[i], keep[i], probs[i], 0.5)
        assert torch.equal(alive[i], ref_alive) and torch.equal(pan[i], ref_pan)
    assert 0 < int(alive.sum()) < int(keep.sum())  # the overlap rule dropped some and kept some


def test_onnxruntime_equals_eager_on_a_scan_and_an_empty_scan(exported):
    det, path, manifest = exported
    assert manifest.kind == 'indoorbev' and manifest.opset == 18
    assert manifest.inputs['points']['shape'] == [1, N_MAX, 4] and list(manifest.outputs) == list(POINT_OUTPUTS)
    assert max(manifest.parity.values()) <= 1e-4
    assert manifest.extra['indoorbev']['min_piece_cells'] == 3  # the head's pieces travel with the graph
    predictor = open_predictor(path)
    assert isinstance(predictor, IndoorBEVOnnxPredictor)
    scans = [_scan(), torch.zeros(0, 4), _scan(5)]  # three scans through a B = 1 graph: chunks
    points, counts = pad_scans(scans, predictor.spec)
    assert counts[1] == 0 and 0 < counts[0] <= 1000  # the 50 rows above the range dropped before padding
    ref = det.decode_tensors(dict(points=points, num_points=counts))
    got = predictor.predict_tensors(scans)
    # the empty scan's raw tensors are float noise (its BEV is constant: the neck's GroupNorm divides the
    # noise by sqrt(eps)), so they are compared where they count: nothing kept, panoptic -1, in both
    full = [0, 2]
    for key in ('scores', 'boxes', 'mask_probs'):
        assert (got[key][full] - ref[key][full]).abs().max() <= 1e-4, key
    for key in ('labels', 'keep', 'panoptic'):
        assert torch.equal(got[key][full], ref[key][full]), key
    for out in (got, ref):
        assert not out['keep'][1].any() and (out['panoptic'][1] == -1).all()
    eager, onnx = det.predict({'points': scans}), predictor.predict({'points': scans})
    # segments to compare: the random weights' 3 kept segments of scan 0 fall into more pieces
    assert int(got['keep'][0].sum()) == 3 and len(eager[0]['labels']) > 3 and len(eager[2]['labels']) > 0
    assert len(onnx[1]['labels']) == 0 and (onnx[1]['panoptic'] == -1).all()  # the empty scan: nothing
    for e, o in zip(eager, onnx):
        assert list(o) == list(e)
        for key in ('masks', 'labels', 'panoptic'):
            assert torch.equal(o[key], e[key]), key
        for key in ('scores', 'boxes'):
            assert torch.allclose(o[key], e[key], atol=1e-4), key
    gt = _batch()
    batch = dict(gt_masks=gt['gt_masks'] * 3, gt_labels=gt['gt_labels'] * 3, gt_boxes=gt['gt_boxes'] * 3)
    metrics = []
    for preds in (eager, onnx):
        metric = BEVMaskMetric(classes=('a', 'b', 'c'))
        metric.process(batch, preds)
        metrics.append(metric.compute())
    assert metrics[0].keys() == metrics[1].keys()
    for key, value in metrics[0].items():
        assert value == pytest.approx(metrics[1][key], abs=1e-4, nan_ok=True), key


def test_a_scan_over_n_max_is_cropped_with_a_warning_or_refused(exported):
    det, path, _ = exported
    g = torch.Generator().manual_seed(3)
    big = torch.rand(1500, 4, generator=g) * torch.tensor([3.0, 3.0, 2.5, 255]) - torch.tensor([1.5, 1.5, 0.4, 0])
    with pytest.warns(PointCapacityWarning, match=r'1500 points inside the range, more than the 1024 \(N_max\)'):
        got = IndoorBEVOnnxPredictor(path).predict({'points': [big]})[0]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', PointCapacityWarning)
        points, counts = pad_scans([big], dict(IndoorBEVOnnxPredictor(path).spec))
    ref = det.predict({'points': [points[0, :int(counts[0])]]})[0]  # eager on the kept (evenly strided) points
    assert counts.tolist() == [N_MAX] and torch.equal(got['panoptic'], ref['panoptic'])
    with pytest.raises(PointCapacityError, match=r'scan 0 has 1500 points .* the 1024 \(N_max\)'):
        IndoorBEVOnnxPredictor(path, overflow='error').predict({'points': [big]})


def test_bad_opset_and_input_shape_are_named(exported, tmp_path):
    det, path, _ = exported
    with pytest.raises(ExportError, match=r"opset 17.*AxisFusionPCCN.forward_padded.*ScatterElements.*'max'"):
        export_model(det, point_sample(det, 1, 64), str(tmp_path), opset=17)
    predictor = IndoorBEVOnnxPredictor(path)
    with pytest.raises(ManifestError, match=r'points of shape \(1, 1024, 4\) \(export.json\) but got \(1, 512, 4\)'):
        predictor.run(dict(points=torch.zeros(1, 512, 4).numpy(), num_points=torch.zeros(1, dtype=torch.long).numpy()))


def test_dynamic_batch_graph_traced_on_one_scan_runs_three(tmp_path):
    det = _model()
    manifest = export_model(det, point_sample(det, 1, N_MAX), str(tmp_path), dynamic_batch=True)
    assert manifest.inputs['points']['shape'] == ['B', N_MAX, 4]
    scans = [_scan(), torch.zeros(0, 4), _scan(5)]
    eager, onnx = det.predict({'points': scans}), IndoorBEVOnnxPredictor(str(tmp_path / 'model.onnx')).predict(
        {'points': scans})
    for e, o in zip(eager, onnx):
        assert torch.equal(o['panoptic'], e['panoptic']) and torch.equal(o['labels'], e['labels'])
        # the instance set of mask AP (every query): equal too, and empty for the scan without points
        assert torch.equal(o['inst_labels'], e['inst_labels']) and torch.equal(o['inst_masks'], e['inst_masks'])
        assert torch.allclose(o['inst_scores'], e['inst_scores'], atol=1e-4)
    assert len(eager[1]['inst_labels']) == 0 and len(eager[0]['inst_labels']) > len(eager[0]['labels'])


def test_an_export_without_the_instance_set_splits_as_the_eager_head(exported):
    det, path, manifest = exported
    predictor = IndoorBEVOnnxPredictor(path)
    assert predictor.spec['instance_set'] is True and predictor.spec['min_piece_cells'] == 3
    got = predictor.predict_tensors([_scan()])
    lean = split_mask_outputs(got, spec=dict(predictor.spec, instance_set=False))[0]
    det.head.instance_set = False  # what `--cfg-options model.head.instance_set=False` exports
    try:
        eager = det.predict({'points': [_scan()]})[0]
    finally:
        det.head.instance_set = True
    assert not any(k.startswith('inst_') for k in lean) and lean.keys() == eager.keys()
    assert torch.equal(lean['panoptic'], eager['panoptic']) and torch.equal(lean['labels'], eager['labels'])
    assert len(lean['labels']) > 0


def test_quantify_self_attention_head_exports_with_parity(tmp_path):
    det = _detector(self_attn='quantify').eval()
    manifest = export_model(det, point_sample(det, 1, 256), str(tmp_path))  # ExportError beyond 1e-4
    assert manifest.kind == 'indoorbev' and max(manifest.parity.values()) <= 1e-4
