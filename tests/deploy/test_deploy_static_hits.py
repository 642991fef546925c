"""The export's static hit sets: the graph samples, per camera, only the BEV queries its rig can see
(constant indices baked from the calibrations), equals eager within 1e-4, and an input whose cameras see
queries outside the baked sets is refused with the count and what to do."""
import copy
import math
import os

import pytest
import torch

from bevstack.benchmarks.rig import ring_rig
from bevstack.deploy import OnnxPredictor, export_model, load_manifest, prepare_for_export
from bevstack.deploy.predictor import align_near_ties
from bevstack.deploy.static_hits import HIT_OVERFLOW, HitSetError, hit_mask
from bevstack.models.attention.spatial_cross import project_reference_points
from deploy_helpers import IMG_HW, small_model

ATOL = 1e-4


def _rig(yaw_deg: float = 0.0, forward: float = 0.0) -> torch.Tensor:
    """(1, 6, 4, 4) the benchmark ring rig, the ego turned by ``yaw_deg`` and moved ``forward`` m."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    move = torch.eye(4)
    move[:2, :2] = torch.tensor([[c, s], [-s, c]])
    move[0, 3] = -forward
    return (ring_rig(*IMG_HW) @ move)[None]


@pytest.fixture(scope='module')
def batches():
    """Noise images (normalised) on three nearby calibrations of the ring rig, as B = 1 batches."""
    g = torch.Generator().manual_seed(0)
    return [dict(img=torch.randn(1, 6, 3, *IMG_HW, generator=g), ego2img=rig,
                 metas=[dict(sample_token=f's{i}', img_shape=IMG_HW)])
            for i, rig in enumerate((_rig(), _rig(0.5, 0.3), _rig(-0.3, 0.6)))]


def _calibrations(batches):
    return torch.cat([b['ego2img'] for b in batches])  # (S, N_cam, 4, 4)


def _exact_hits(model, calibrations) -> torch.Tensor:
    """(N_cam,) queries whose reference points some calibration projects into the image (the eager rule)."""
    ref = model.bev_encoder.ref_points_3d
    _, valid = project_reference_points(ref.expand(len(calibrations), -1, -1, -1), calibrations, IMG_HW)
    return valid.any(-1).any(0).sum(-1)


@pytest.fixture(scope='module')
def baked_export(batches, tmp_path_factory):
    """The small tiny model, hit sets of the first two fixture frames baked with no margin."""
    configured = small_model()  # gather_hits=True: the eager reference as configured
    model = prepare_for_export(copy.deepcopy(configured), _calibrations(batches[:2]), IMG_HW, margin=0.0)
    out = tmp_path_factory.mktemp('static_hits')
    manifest = export_model(model, dict(img=batches[0]['img'], ego2img=batches[0]['ego2img']), str(out))
    return configured, model, manifest, os.path.join(str(out), 'model.onnx')


def test_hit_mask_without_margin_is_the_eager_hit_rule(batches):
    model = small_model()
    cal = _calibrations(batches)
    assert torch.equal(hit_mask(model.bev_encoder.ref_points_3d, cal, IMG_HW).sum(-1), _exact_hits(model, cal))
    grown = hit_mask(model.bev_encoder.ref_points_3d, cal, IMG_HW, margin=0.05)
    assert (grown.sum(-1) > _exact_hits(model, cal)).all()  # a margin adds queries at every image edge


def test_static_hits_equal_the_eager_gather(batches):
    configured = small_model()
    static = prepare_for_export(copy.deepcopy(configured), _calibrations(batches), IMG_HW, margin=0.05)
    for batch in batches:
        with torch.no_grad():
            ref, got = configured.decode_tensors(batch), static.decode_tensors(batch)
        for key in ('boxes', 'scores', 'map_probs', 'trajs'):
            assert (ref[key] - got[key]).abs().max().item() <= 1e-5, key
        assert all(int(m.hit_overflow.sum()) == 0 for m in static.modules() if getattr(m, 'static_hits', None))


def test_graph_samples_exactly_the_hit_count(baked_export, batches):
    import onnx
    import onnxruntime as ort
    configured, model, manifest, path = baked_export
    hits = _exact_hits(model, _calibrations(batches[:2]))
    assert manifest.hit_sets['per_camera'] == hits.tolist() and manifest.hit_sets['margin'] == 0.0
    assert manifest.hit_sets['sampled'] < manifest.hit_sets['every_query']
    graph = onnx.load(path)
    grids = [n.input[1] for n in graph.graph.node if n.op_type == 'GridSample' and 'cross_attn' in n.name]
    graph.graph.output.extend([onnx.ValueInfoProto(name=n) for n in grids])  # the grids as extra outputs
    session = ort.InferenceSession(graph.SerializeToString(), providers=['CPUExecutionProvider'])
    shapes = session.run(grids, {k: batches[0][k].numpy() for k in ('img', 'ego2img')})
    n_levels, n_layers = 4, 1
    assert len(shapes) == len(hits) * n_levels * n_layers  # one GridSample per camera and level
    sampled = [s.shape[1] for s in shapes]  # the grid's query axis: (B*M, Q, P, 2), camera by camera
    assert sampled == [int(h) for h in hits for _ in range(n_levels)]


def test_baked_export_equals_eager_as_configured(baked_export, batches):
    configured, model, manifest, path = baked_export
    assert manifest.outputs[HIT_OVERFLOW]['dtype'] == 'int64' and max(manifest.parity.values()) <= ATOL
    predictor = OnnxPredictor(path, threads=2)
    for batch in batches[:2]:
        with torch.no_grad():
            eager = configured.decode_tensors(batch)
        got, _ = align_near_ties(eager, predictor.predict_tensors(batch))
        assert list(got) == list(eager)  # hit_overflow is checked and dropped
        for key, value in eager.items():
            if value.dtype in (torch.bool, torch.int64):
                assert torch.equal(got[key], value), key
            else:
                assert (got[key] - value).abs().max().item() <= ATOL, key
    assert load_manifest(path) == manifest


def test_an_input_outside_the_baked_sets_is_refused(baked_export, batches):
    _, _, _, path = baked_export
    predictor = OnnxPredictor(path, threads=2)
    other_rig = dict(batches[0], ego2img=_rig(20.0))  # the rig turned: other queries hit
    with pytest.raises(HitSetError, match=r'BEV queries .* outside the hit sets baked into the export.*--hit-sets'):
        predictor.predict(other_rig)
