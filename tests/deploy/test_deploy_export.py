"""ONNX export of the single-frame models: onnxruntime equals eager fp32 on fixture batches (1e-4),
export.json round-trips, wrong inputs are refused before running, non-exportable parts are named."""
import json
import os

import numpy as np
import pytest
import torch

from bevstack.deploy.predictor import align_near_ties
from bevstack.deploy import (ExportError, OnnxPredictor, check_inputs, export_model, load_manifest,
                             prepare_for_export, split_outputs)
from deploy_helpers import IMG_HW, QUERY_HEAD, STD, fixture_batches, small_model

ATOL = 1e-4


def _export(model, batch, out_dir, **kwargs):
    prepare_for_export(model)
    return export_model(model, dict(img=batch['img'], ego2img=batch['ego2img']), str(out_dir), **kwargs)


@pytest.fixture(scope='module')
def batches(_synthetic_dataset_cfg):
    return fixture_batches(_synthetic_dataset_cfg)


@pytest.fixture(scope='module')
def tiny_export(batches, tmp_path_factory):
    model = small_model()
    out = tmp_path_factory.mktemp('tiny_onnx')
    return model, _export(model, batches[0], out), os.path.join(str(out), 'model.onnx')


def _assert_parity(model, path, batches):
    """Raw decoded tensors within ATOL, the same kept boxes (valid mask, labels) per fixture batch."""
    predictor = OnnxPredictor(path, threads=2)
    for batch in batches:
        with torch.no_grad():
            eager = model.decode_tensors(batch)
        got, _ = align_near_ties(eager, predictor.predict_tensors(batch))  # near-equal scores may swap rows
        assert list(got) == list(eager)
        for key, value in eager.items():
            if value.dtype in (torch.bool, torch.int64):
                assert torch.equal(got[key], value), key
            else:
                assert (got[key] - value).abs().max().item() <= ATOL, key
        eager_preds, ort_preds = model.predict(batch), predictor.predict(batch)
        for e, o in zip(eager_preds, ort_preds):
            assert list(o) == list(e) and o['sample_token'] == e['sample_token']
            assert torch.equal(o['labels'], e['labels']) and o['boxes'].shape == e['boxes'].shape
            for key in ('boxes', 'scores', 'map_probs', 'trajs', 'traj_scores'):
                assert (o[key] - e[key]).abs().max().item() <= ATOL, key


def test_tiny_config_exports_and_onnxruntime_equals_eager(tiny_export, batches):
    model, manifest, path = tiny_export
    assert manifest.inputs['img'] == dict(shape=[1, 6, 3, *IMG_HW], dtype='float32')
    assert manifest.outputs['boxes']['shape'] == [1, 20, 9] and manifest.outputs['valid']['dtype'] == 'bool'
    assert max(manifest.parity.values()) <= ATOL
    _assert_parity(model, path, batches)


def test_eager_predict_is_the_valid_rows_of_decode(batches):
    model = small_model()
    with torch.no_grad():
        decoded = model.decode_tensors(batches[0])
    split = split_outputs(decoded, batches[0]['metas'])
    eager = model.predict(batches[0])
    for key, value in eager[0].items():
        assert torch.equal(split[0][key], value) if torch.is_tensor(value) else split[0][key] == value, key


def test_std_attention_twin_exports_with_a_dynamic_batch(batches, tmp_path):
    model = small_model(STD)
    manifest = _export(model, batches[0], tmp_path, dynamic_batch=True)
    assert manifest.inputs['img']['shape'][0] == 'B'
    pair = dict(img=torch.cat([b['img'] for b in batches]), ego2img=torch.cat([b['ego2img'] for b in batches]),
                metas=[b['metas'][0] for b in batches])  # B = 2 through a graph traced with B = 1
    _assert_parity(model, str(tmp_path / 'model.onnx'), batches + [pair])


def test_query_head_exports(batches, tmp_path):
    model = small_model(det=QUERY_HEAD)
    _export(model, batches[0], tmp_path)
    _assert_parity(model, str(tmp_path / 'model.onnx'), batches[:1])


def test_manifest_round_trips_and_the_shape_check_refuses(tiny_export, batches):
    _, manifest, path = tiny_export
    loaded = load_manifest(path)
    assert loaded == manifest
    with open(os.path.join(os.path.dirname(path), 'export.json')) as f:
        assert json.load(f)['opset'] == 17
    good = {k: batches[0][k].numpy() for k in ('img', 'ego2img')}
    check_inputs(loaded, good)
    wrong_size = dict(good, img=np.zeros((1, 6, 3, 32, 112), np.float32))
    with pytest.raises(ValueError, match=r'\(1, 6, 3, 64, 112\).*\(1, 6, 3, 32, 112\)'):
        check_inputs(loaded, wrong_size)
    predictor = OnnxPredictor(path)
    batch = dict(batches[0], img=batches[0]['img'][:, :5], ego2img=batches[0]['ego2img'][:, :5])
    with pytest.raises(ValueError, match=r'\(1, 6, 3, 64, 112\).*\(1, 5, 3, 64, 112\)'):
        predictor.predict(batch)
    with pytest.raises(ValueError, match='missing keys'):
        type(loaded).from_dict({'kind': 'single_frame'}, 'x/export.json')


def test_unprepared_model_names_the_operator_and_module(batches, tmp_path):
    model = small_model()  # gather_hits=True: the data-dependent argsort of the hit queries
    with pytest.raises(ExportError, match=r"Sort.*bev_encoder\.layers\.0\.cross_attn \(SpatialCrossAttention\) "
                                          r"calls torch\.argsort"):
        export_model(model, dict(img=batches[0]['img'], ego2img=batches[0]['ego2img']), str(tmp_path))


def test_missing_extra_says_how_to_install(monkeypatch, tiny_export):
    import sys
    monkeypatch.setitem(sys.modules, 'onnxruntime', None)  # what `import onnxruntime` sees without the extra
    with pytest.raises(ImportError, match=r"pip install -e '\.\[deploy\]'"):
        OnnxPredictor(tiny_export[2])


def test_near_tie_alignment_reorders_only_swapped_rows():
    scores = torch.tensor([[0.9, 0.5, 0.5 + 1e-7, 0.1]])
    boxes = torch.arange(36.0).view(1, 4, 9)
    ref = dict(scores=scores, labels=torch.tensor([[1, 2, 2, 3]]), boxes=boxes, valid=torch.ones(1, 4, dtype=torch.bool))
    swapped = {k: v[:, [0, 2, 1, 3]] for k, v in ref.items()}
    aligned, moved = align_near_ties(ref, swapped)
    assert moved == 2 and all(torch.equal(aligned[k], ref[k]) for k in ref)
    wrong = dict(swapped, boxes=swapped['boxes'] + 1.0)  # a real difference stays a difference
    aligned, moved = align_near_ties(ref, wrong)
    assert moved == 0 and torch.equal(aligned['boxes'], wrong['boxes'])
