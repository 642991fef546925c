"""Streaming ONNX export of the temporal model: over a 4-frame fixture scene onnxruntime (graph -> tracker
-> graph, the state carried by the runtime) equals the eager stream (1e-4, same kept boxes); a new scene
starts from zeros; export.json records the state; too low an opset names the operator and the module."""
import copy
import os

import pytest
import torch

from bevstack.deploy import ExportError, StreamingOnnxPredictor, export_model, load_manifest, open_predictor
from bevstack.deploy import prepare_for_export
from bevstack.deploy.predictor import align_near_ties, split_outputs
from deploy_helpers import ROOT, fixture_batches, small_model

ATOL = 1e-4
TEMPORAL = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny_temporal.py')
OPTIONS = ['model.bev_encoder.spatial.bev_h=25', 'model.bev_encoder.spatial.bev_w=25', 'model.heads.det.max_num=20',
           'model.img_precision=None', 'model.heads.det.conv_precision=None']
TRACKER = dict(type='HistoryVelocity')


def temporal_model():
    model = small_model(TEMPORAL, options=OPTIONS)
    g = torch.Generator().manual_seed(0)
    for p in list(model.bev_encoder.fusion.parameters()) + list(model.bev_encoder.motion.parameters()):
        p.data.normal_(0.0, 0.2, generator=g)  # a fresh fusion is the identity: let the history matter
    return prepare_for_export(model)


@pytest.fixture(scope='module')
def scenes(_synthetic_dataset_cfg):
    """The 4 frames of the first fixture scene and the first frame of the second, as B = 1 batches."""
    from bevstack.registry import DATASETS
    order = DATASETS.build(copy.deepcopy(_synthetic_dataset_cfg)).get_scene_order()
    first, second = order[0][1], order[1][1]
    assert len(first) == 4
    batches = fixture_batches(_synthetic_dataset_cfg, first + second[:1])
    return batches[:4], batches[4]


@pytest.fixture(scope='module')
def exported(scenes, tmp_path_factory):
    model = temporal_model()
    out = tmp_path_factory.mktemp('stream_onnx')
    frame = scenes[0][0]
    manifest = export_model(model, dict(img=frame['img'], ego2img=frame['ego2img']), str(out), tracker=TRACKER)
    return model, manifest, os.path.join(str(out), 'model.onnx')


def _tol(key: str, ref: torch.Tensor) -> torch.Tensor:
    """ATOL; for trajectories ATOL per metre beyond 1 m: a box velocity within ATOL (the tracker refits it
    from the graph's centres) moves a constant-velocity forecast by ATOL x its horizon (seconds)."""
    return ATOL * ref.abs().clamp_min(1.0) if key in ('trajs',) else torch.full_like(ref, ATOL)


def _assert_close(got: dict, ref: dict, what: str) -> None:
    got, _ = align_near_ties(ref, got)  # near-equal scores may swap rows
    assert list(got) == list(ref), what
    for key, value in ref.items():
        if value.dtype in (torch.bool, torch.int64):
            assert torch.equal(got[key], value), (what, key)
        else:
            assert ((got[key] - value).abs() <= _tol(key, value)).all(), (what, key, (got[key] - value).abs().max())


def test_export_json_records_the_streaming_state(exported):
    model, manifest, path = exported
    assert load_manifest(path) == manifest and manifest.kind == 'streaming' and manifest.opset == 20
    assert manifest.state == {'cur_bev': 'hist_bev', 'cur_values': 'hist_values'}
    assert manifest.inputs['hist_bev']['shape'] == [1, 4, 64, 25, 25] and manifest.inputs['prev2cur']['dtype'] == 'float64'
    assert manifest.inputs['hist_valid']['dtype'] == 'bool'
    assert manifest.stream['after_tracker'] == ['motion'] and manifest.stream['tracker'] == TRACKER
    assert os.path.isfile(os.path.join(os.path.dirname(path), manifest.stream['motion']['file']))
    assert max(manifest.parity.values()) <= ATOL and max(manifest.stream['motion']['parity'].values()) <= ATOL


def test_streaming_export_equals_the_eager_stream_over_a_scene(exported, scenes):
    model, _, path = exported
    frames = scenes[0]
    eager_tensors, eager_predict = copy.deepcopy(model), copy.deepcopy(model)  # each keeps its own cache
    predictor = open_predictor(path, threads=2)
    assert isinstance(predictor, StreamingOnnxPredictor)
    outputs = []
    for t, batch in enumerate(frames):
        with torch.no_grad():
            ref, eager = eager_tensors.decode_tensors(batch), eager_predict.predict(batch)[0]
        got, _ = align_near_ties(ref, predictor.predict_tensors(batch))
        _assert_close(got, ref, f'frame {t}')
        ort = split_outputs(got, batch['metas'])[0]  # the kept rows: the eager streamed predict
        assert list(ort) == list(eager) and ort['sample_token'] == eager['sample_token']
        assert torch.equal(ort['labels'], eager['labels']) and ort['boxes'].shape == eager['boxes'].shape
        for key in ('boxes', 'scores', 'map_probs', 'trajs', 'traj_scores'):
            assert ((ort[key] - eager[key]).abs() <= _tol(key, eager[key])).all(), (t, key)
        outputs.append(got)
    # the state was carried: the last frame differs from a fresh start on it
    fresh = open_predictor(path).predict_tensors(frames[-1])
    assert (fresh['map_probs'] - outputs[-1]['map_probs']).abs().max().item() > 1e-3


def test_scene_change_starts_from_zeros(exported, scenes):
    model, _, path = exported
    frames, new_scene = scenes
    streamed = open_predictor(path)
    for batch in frames:
        streamed.predict(batch)
    after = streamed.predict_tensors(new_scene)
    fresh = open_predictor(path).predict_tensors(new_scene)
    assert list(after) == list(fresh)
    for key, value in fresh.items():
        assert torch.equal(after[key], value) if value.dtype in (torch.bool, torch.int64) else \
            torch.allclose(after[key], value, atol=1e-6), key
    with torch.no_grad():
        _assert_close(after, copy.deepcopy(model).decode_tensors(new_scene), 'first frame of a new scene')


def test_too_low_an_opset_names_the_operator_and_module(scenes, tmp_path):
    frame = scenes[0][0]
    with pytest.raises(ExportError, match=r'affine_grid_generator.*bev_encoder \(TemporalBEVEncoder\)'):
        export_model(temporal_model(), dict(img=frame['img'], ego2img=frame['ego2img']), str(tmp_path), opset=17,
                     tracker=TRACKER)


def test_the_documented_runtime_loop_equals_the_predictor(exported, scenes):
    _, _, path = exported
    with open(os.path.join(ROOT, 'docs', 'deployment.md')) as f:
        code = f.read().split('<!-- streaming-loop -->\n```python\n', 1)[1].split('```', 1)[0]
    frames = scenes[0] + [scenes[1]]  # a scene, then the first frame of the next
    env = dict(onnx_path=path, frames=frames)
    exec(compile(code, 'docs/deployment.md', 'exec'), env)
    predictor = open_predictor(path)
    for frame, res in zip(frames, env['results']):
        ref = predictor.predict(frame)[0]
        assert torch.equal(torch.from_numpy(res['labels']), ref['labels'])
        for key in ('boxes', 'map_probs', 'trajs', 'traj_scores'):
            assert torch.allclose(torch.from_numpy(res[key]), ref[key], atol=1e-6), key
