"""ONNX export of the dense-map families: the semantic/elevation CoarseFineBEVDetector (tools/export.py on
the tiny config, smaller) and the drivable ImageSegmentor (segmenter graph + the rejection in Python):
onnxruntime equals eager (1e-4; argmax outputs equal except near-ties), export.json round-trips,
inputs of another shape are refused, a non-exportable sampler mode is named."""
import json
import os

import pytest
import torch

from bevstack.deploy import load_manifest, open_predictor, prepare_for_export
from bevstack.deploy.manifest import ExportManifest, ManifestError
from deploy_helpers import ROOT, load_tool, metrics_of_both_backends

ATOL = 1e-4
SEMELEV = os.path.join(ROOT, 'configs', 'semelev', 'pointbev_semelev_r18_synthetic_tiny.py')
DRIVABLE = os.path.join(ROOT, 'configs', 'drivable', 'segformer_b0_offroad_synthetic_tiny.py')
# the tiny config smaller still: a 24 x 24 BEV (the sampler's budget cut to fit), 48 x 64 images
SEMELEV_SMALL = ['bev_size=[24,24]', 'model.sampler.n_coarse=100', 'model.sampler.n_fine=100',
                 'model.sampler.n_anchor=4', 'model.sampler.fine_patch_size=3']
SEMELEV_HW = (48, 64)


def _model(config, options=(), seed=0, drop_counts=False):
    """The model tools/export.py builds for ``--random-weights seed`` (seeded, then built)."""
    from bevstack.config import Config, parse_cfg_options
    from bevstack.engine import build_model
    from bevstack.engine.build import register_builtins
    register_builtins()
    cfg = Config.fromfile(config)
    cfg.merge_from_dict(parse_cfg_options(list(options)))
    model_cfg = cfg.to_dict()['model']
    if drop_counts:  # the ENet class counts read the train labels; random weights need none
        model_cfg['decode_head']['loss']['class_counts'] = None
    torch.manual_seed(seed)
    return build_model(model_cfg).eval()


def _near_tie(probs: torch.Tensor, dim: int, tol: float = 1e-4) -> torch.Tensor:
    """Where the two largest entries along ``dim`` are within ``tol``: an argmax may go either way."""
    top = probs.topk(2, dim=dim).values
    return (top.select(dim, 0) - top.select(dim, 1)).abs() <= tol


def _assert_argmax_equal(got, ref, tie):
    assert got.shape == ref.shape and got.dtype == ref.dtype
    differ = got != ref
    assert not (differ & ~tie).any(), f'{int((differ & ~tie).sum())} cells differ without a near-tie'


@pytest.fixture(scope='module')
def semelev_export(tmp_path_factory):
    out = tmp_path_factory.mktemp('semelev_onnx')
    assert load_tool('export').main([SEMELEV, '--random-weights', '0', '--out', str(out), '--img-size',
                                     *map(str, SEMELEV_HW), '--cfg-options', *SEMELEV_SMALL]) == 0
    return _model(SEMELEV, SEMELEV_SMALL), str(out / 'model.onnx')


def _semelev_batch(seed):
    from bevstack.deploy.semelev_export import export_sample
    from bevstack.config import Config
    sample = export_sample(Config.fromfile(SEMELEV), None, 1, SEMELEV_HW)  # the robot rig's ego2img
    g = torch.Generator().manual_seed(seed)
    return dict(img=torch.randn(sample['img'].shape, generator=g), ego2img=sample['ego2img'],
                metas=[dict(sample_token=f's{seed}', img_shape=SEMELEV_HW)])


def test_semelev_tiny_config_exports_and_onnxruntime_equals_eager(semelev_export):
    model, path = semelev_export
    manifest = load_manifest(path)
    assert manifest.kind == 'semelev' and list(manifest.inputs) == ['img', 'ego2img']
    assert manifest.inputs['img'] == dict(shape=[1, 4, 3, *SEMELEV_HW], dtype='float32')
    assert manifest.inputs['ego2img'] == dict(shape=[1, 4, 4, 4], dtype='float32')
    assert manifest.outputs == {'sem_labels': dict(shape=[1, 24, 24], dtype='int64'),
                                'sem_probs': dict(shape=[1, 5, 24, 24], dtype='float32'),
                                'elev': dict(shape=[1, 24, 24], dtype='float32')}
    assert manifest.parity['sem_probs'] <= ATOL and manifest.parity['elev.n_differ'] <= 1
    predictor = open_predictor(path, threads=1)
    assert type(predictor).__name__ == 'SemElevOnnxPredictor'
    elev_head = model.heads['elev']
    for seed in (1, 2):
        batch = _semelev_batch(seed)
        eager, got = model.predict(batch)[0], predictor.predict(batch)[0]
        assert list(got) == list(eager) == ['sample_token', 'sem_labels', 'sem_probs', 'elev']
        assert got['sample_token'] == f's{seed}'
        assert (got['sem_probs'] - eager['sem_probs']).abs().max().item() <= ATOL
        _assert_argmax_equal(got['sem_labels'], eager['sem_labels'], _near_tie(eager['sem_probs'], 0))
        with torch.no_grad():  # the elevation bins' own near-ties (the eager logits of this batch)
            feats = model.image_features(batch)
            bev, _ = model.bev_at(feats, batch, model.sample_cells(feats, batch), sparse=False)
            bins = elev_head(bev)[0].softmax(0)
        bin_of = lambda e: ((e - elev_head.lo) / elev_head.width).floor().long()  # noqa: E731
        _assert_argmax_equal(bin_of(got['elev']), bin_of(eager['elev']), _near_tie(bins, 0))
        assert got['elev'].dtype == torch.float32 and float(got['elev'].min()) >= elev_head.lo


def test_semelev_export_json_round_trips_and_other_shapes_are_refused(semelev_export):
    model, path = semelev_export
    with open(os.path.join(os.path.dirname(path), 'export.json')) as f:
        data = json.load(f)
    manifest = ExportManifest.from_dict(data)
    assert manifest == load_manifest(path) and manifest.extra['random_weights_seed'] == 0
    assert manifest.config.endswith('pointbev_semelev_r18_synthetic_tiny.py') and manifest.checkpoint is None
    predictor = open_predictor(path)
    batch = _semelev_batch(1)
    wrong = dict(batch, img=batch['img'][:, :3])  # three cameras: the graph was traced for four
    with pytest.raises(ManifestError, match=r'img of shape \(1, 4, 3, 48, 64\)'):
        predictor.predict(wrong)
    with pytest.raises(ManifestError, match='img_shape'):  # eager would project onto another image size
        predictor.predict(dict(batch, metas=[dict(sample_token='x', img_shape=(96, 128))]))


def test_semelev_sampled_inference_mode_is_named_not_exported(tmp_path):
    from bevstack.deploy.semelev_export import export_semelev
    model = prepare_for_export(_model(SEMELEV, SEMELEV_SMALL + ["model.sampler.val_mode='rnd_pillars'"]))
    with pytest.raises(NotImplementedError, match="val_mode='rnd_pillars'.*issue 27"):
        export_semelev(model, _semelev_batch(0), str(tmp_path))
    assert not (tmp_path / 'model.onnx').exists()


def _plane_depth(hw, intrinsic, height=0.8):
    """Depth of a level ground plane ``height`` m below the camera (pixels above the horizon: 0, invalid)."""
    v = torch.arange(hw[0], dtype=torch.float32)[:, None].expand(*hw)
    dy = (v - intrinsic[1, 2]) / intrinsic[1, 1]
    return torch.where(dy > 1e-3, height / dy.clamp(min=1e-3), torch.zeros_like(dy))


def test_drivable_segmenter_exports_and_the_rejection_runs_after_it(tmp_path):
    from bevstack.config import Config, parse_cfg_options
    from bevstack.deploy.drivable_export import export_drivable
    hw = (64, 96)
    from bevstack.models.detectors.image_segmentor import reject
    # random weights label fewer drivable pixels than a trained model: a smaller RANSAC minimum, every pixel
    options = ['model.rejection.n_points=20', 'model.rejection.pixel_stride=1']
    model = prepare_for_export(_model(DRIVABLE, options, drop_counts=True))
    cfg = Config.fromfile(DRIVABLE)
    cfg.merge_from_dict(parse_cfg_options(options))
    rejection = cfg.to_dict()['model']['rejection']
    g = torch.Generator().manual_seed(0)
    manifest = export_drivable(model, dict(img=torch.randn(1, 3, *hw, generator=g)), str(tmp_path), rejection,
                               dynamic_batch=True)  # traced with B = 1, run with B = 2
    path = str(tmp_path / 'model.onnx')
    assert manifest.kind == 'drivable' and manifest.outputs == {'seg_labels': dict(shape=['B', *hw], dtype='int64')}
    assert manifest.postprocess == dict(rejection=rejection) and load_manifest(path) == manifest
    predictor = open_predictor(path)
    assert type(predictor).__name__ == 'DrivableOnnxPredictor'
    k = torch.tensor([[80.0, 0, hw[1] / 2], [0, 80.0, hw[0] / 2], [0, 0, 1]])
    depth = _plane_depth(hw, k)
    depth[40:50, 30:60] *= 0.7  # a raised patch: off the plane, rejected where it is labelled drivable
    rejected = 0
    img = torch.randn(2, 3, *hw, generator=torch.Generator().manual_seed(1))
    batch = dict(img=img, depth=depth[None].repeat(2, 1, 1), intrinsic=k[None].repeat(2, 1, 1),
                 metas=[dict(sample_token='d1'), dict(sample_token='d2')])
    with torch.no_grad():
        probs = model.forward_tensor(batch).softmax(1)
    for i, (eager, got) in enumerate(zip(model.predict(batch), predictor.predict(batch))):
        assert list(got) == list(eager) == ['sample_token', 'seg_labels', 'seg_labels_rejected', 'plane_found']
        assert got['sample_token'] == f'd{i + 1}'
        _assert_argmax_equal(got['seg_labels'], eager['seg_labels'], _near_tie(probs[i], 0))
        # the rejection of the graph's labels: eager's when they are the same (seeded RANSAC), else the same step
        ref = eager if torch.equal(got['seg_labels'], eager['seg_labels']) else \
            reject(model.rejection, got['seg_labels'], batch, i)
        assert torch.equal(got['seg_labels_rejected'], ref['seg_labels_rejected'])
        assert got['plane_found'] == ref['plane_found'] and got['plane_found']
        rejected += int((got['seg_labels_rejected'] != got['seg_labels']).sum())
    assert rejected > 0  # the raised patch lost drivable pixels
    with pytest.raises(ManifestError, match='img of shape'):
        predictor.predict(dict(img=torch.zeros(1, 3, 32, 96)))
    no_depth = predictor.predict(dict(img=img[:1]))[0]  # no depth in the batch: no rejection, as eager
    assert list(no_depth) == ['sample_token', 'seg_labels']


def test_export_tool_names_a_family_it_cannot_export(tmp_path, monkeypatch, capsys):
    from bevstack.deploy import families
    from bevstack.errors import UsageError
    with pytest.raises(UsageError, match="model.type='NoSuchDetector' has no ONNX export"):
        families.family_module('NoSuchDetector')
    monkeypatch.setitem(families.FAMILIES, 'CoarseFineBEVDetector', 'bevstack.deploy.no_such_family_export')
    assert load_tool('export').main([SEMELEV, '--random-weights', '0', '--out', str(tmp_path)]) != 0
    assert 'not built yet (issue 27' in capsys.readouterr().err
    with pytest.raises(UsageError, match="kind='nothing'"):
        families.predictor_class('nothing')


def test_test_py_scores_the_semelev_export_with_the_eager_metrics(robot_root, tmp_path):
    """tools/test.py --backend onnxruntime on the tiny robot world (labels at 0.5 m: a 40 x 40 grid)."""
    from bevstack.datasets.bev_labels import LabelConfig, generate_bev_labels
    from fixtures_robot import ROBOT_VERSION
    labels = robot_root / 'bev_labels_export'
    if not labels.exists():
        generate_bev_labels(robot_root, ROBOT_VERSION, LabelConfig(res=0.5, min_points=1), out=labels,
                            previews=False, progress=False)
    opts = ['bev_size=[40,40]', 'model.sampler.n_coarse=100', 'model.sampler.n_fine=100', 'model.sampler.n_anchor=4',
            'model.sampler.fine_patch_size=3', f'data_root={robot_root}', 'label_dir=bev_labels_export',
            'data.samples_per_gpu=1']
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=_model(SEMELEV, opts, seed=3).state_dict()), ckpt)
    out = tmp_path / 'onnx'
    assert load_tool('export').main([SEMELEV, str(ckpt), '--out', str(out), '--img-size', '72', '96',
                                     '--cfg-options', *opts]) == 0
    eager, _ = metrics_of_both_backends(SEMELEV, ckpt, out / 'model.onnx', opts, tmp_path)
    assert {'semelev/mIoU_out', 'semelev/MAE_out'} <= set(eager), sorted(eager)
    assert eager['semelev/mIoU_out'] > 0 and eager['semelev/MAE_out'] > 0  # scored, not empty


def test_test_py_scores_the_drivable_export_with_the_eager_metrics(tmp_path):
    """tools/test.py --backend onnxruntime on a tiny off-road world: the rejection runs after the graph."""
    pytest.importorskip('nuscenes')
    from bevstack.datasets.synthetic.offroad import generate_offroad_world
    root = generate_offroad_world(tmp_path / 'world', scenes=2, samples_per_scene=2, image_size=(96, 64), seed=1,
                                  progress=False, workers=1)
    opts = [f'data_root={root}', 'img_wh=[96,64]', 'data.samples_per_gpu=1']
    ckpt = tmp_path / 'random.pth'
    torch.save(dict(state_dict=_model(DRIVABLE, drop_counts=True, seed=3).state_dict()), ckpt)
    out = tmp_path / 'onnx'
    assert load_tool('export').main([DRIVABLE, str(ckpt), '--out', str(out), '--cfg-options', *opts]) == 0
    assert load_manifest(str(out / 'model.onnx')).inputs['img']['shape'] == [1, 3, 64, 96]
    eager, _ = metrics_of_both_backends(DRIVABLE, ckpt, out / 'model.onnx', opts, tmp_path)
    assert {'drivable/IoU_road', 'drivable/IoU_road_rejection'} <= set(eager), sorted(eager)
