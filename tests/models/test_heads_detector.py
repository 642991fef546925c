"""MultiTaskBEVDetector built from each config's model section: loss/backward, predict contract,
heads left out, dependency errors."""
import copy
import os

import pytest
import torch

import bevstack.models  # noqa: F401  (registers every model component)
from bevstack.config import Config, _exec_file, merge_dicts
from bevstack.constants import MAP_CLASSES
from bevstack.registry import DETECTORS, HEADS, BuildError
from heads_standins import make_targets

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CONFIGS = ['configs/quantify/quantify_r18_synthetic_tiny.py', 'configs/quantify/quantify_r18_synthetic_tiny_std_attn.py',
           'configs/quantify/quantify_r50_nuscenes.py', 'configs/quantify/quantify_r50_nuscenes_std_attn.py']
MODEL_PARTS = ('model', 'img_size')


def _bases(path):
    bases = _exec_file(path).get('_base_', [])
    return [os.path.join(os.path.dirname(path), b) for b in ([bases] if isinstance(bases, str) else bases)]


def _complete(path):
    """True when ``path`` and its whole ``_base_`` chain exist."""
    return os.path.isfile(path) and all(_complete(b) for b in _bases(path))


def model_section(path):
    """The merged ``model`` of a config. With every base present this is ``Config.fromfile``; bases of
    other areas that are not written yet (datasets/schedules/runtime) hold no model keys and are skipped."""
    path = os.path.join(ROOT, path)
    if _complete(path):
        return Config.fromfile(path).to_dict()
    merged = {}
    for base_path in _bases(path):
        if os.path.isfile(base_path):
            merged = merge_dicts(merged, model_section(os.path.relpath(base_path, ROOT)))
        else:
            assert '/models/' not in base_path, f'{path}: model base {base_path} is missing'
    raw = _exec_file(path)
    return merge_dicts(merged, {k: v for k, v in raw.items() if k in MODEL_PARTS})


def shrink(model_cfg):
    """The same architecture at toy sizes, so that r50 configs run in a test (pretrained loading off)."""
    cfg = copy.deepcopy(model_cfg)
    cfg['img_backbone']['init_cfg'] = None
    enc = cfg['bev_encoder']
    enc.update(bev_h=8, bev_w=8, num_layers=1)
    det = cfg['heads']['det']
    if det['type'] == 'QuantifyDetHead':
        det.update(num_query=12, num_layers=2)
    det.update(max_num=10)
    cfg['heads']['map'].update(map_size=(40, 24))
    return cfg


def tiny_batch(b=2, h=32, w=64, counts=(3, 2), depth_stride=8):
    g = torch.Generator().manual_seed(0)
    ego2img = torch.zeros(b, 6, 4, 4)
    yaws = torch.arange(6) * (2 * torch.pi / 6)
    for cam, yaw in enumerate(yaws):  # six pinhole cameras around the ego, looking outwards
        c, s = torch.cos(yaw), torch.sin(yaw)
        rot = torch.tensor([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])  # ego -> camera (x right, y down, z fwd)
        k = torch.tensor([[w / 2, 0, w / 2], [0, w / 2, h / 2], [0, 0, 1.0]])
        ego2img[:, cam, :3, :3] = k @ rot
        ego2img[:, cam, 3, 3] = 1
    batch = dict(img=torch.randn(b, 6, 3, h, w, generator=g), ego2img=ego2img,
                 gt_depth=torch.rand(b, 6, h // depth_stride, w // depth_stride, generator=g) * 60,
                 gt_map=(torch.rand(b, len(MAP_CLASSES), 40, 24, generator=g) > 0.7).to(torch.uint8),
                 metas=[dict(sample_token=f'tok{i}', img_shape=(h, w)) for i in range(b)])
    batch.update(make_targets(list(counts)))
    return batch


@pytest.mark.parametrize('path', CONFIGS)
def test_detector_builds_from_config_and_trains_one_step(path):
    torch.manual_seed(0)
    cfg = model_section(path)
    model = DETECTORS.build(shrink(cfg['model']))
    batch = tiny_batch()
    losses = model(batch, mode='loss')
    det_keys = (('det.loss_cls', 'det.loss_bbox', 'det.d0.loss_cls') if cfg['model']['heads']['det']['type'] ==
                'QuantifyDetHead' else ('det.loss_heatmap', 'det.loss_bbox'))
    for key in det_keys + ('det.loss_attr', 'map.loss_bce', 'map.loss_dice', 'motion.loss_reg', 'motion.loss_cls'):
        assert key in losses and losses[key].ndim == 0 and torch.isfinite(losses[key]), key
    sum(v for k, v in losses.items() if 'loss' in k).backward()
    trainable = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    dead = [n for n, p in trainable if p.grad is None]
    assert not dead, f'no gradient reached {dead[:10]}'


def test_std_twins_differ_only_in_attention_type():
    for quantify, std in ((CONFIGS[0], CONFIGS[1]), (CONFIGS[2], CONFIGS[3])):
        a, b = model_section(quantify), model_section(std)
        assert a['model']['bev_encoder']['self_attn']['type'] == 'QuantifyAttention'
        assert b['model']['bev_encoder']['self_attn']['type'] == 'MultiheadAttention'
        with_decoder = 'self_attn' in a['model']['heads']['det']  # the dense CenterDetHead has no attention
        if with_decoder:
            assert b['model']['heads']['det']['self_attn']['type'] == 'MultiheadAttention'
        for cfg in (a, b):
            cfg['model']['bev_encoder']['self_attn']['type'] = 'X'
            if with_decoder:
                cfg['model']['heads']['det']['self_attn']['type'] = 'X'
        assert a == b


def test_paper_config_values():
    m = model_section('configs/quantify/quantify_r50_nuscenes.py')
    assert m['model']['img_backbone']['depth'] == 50 and tuple(m['img_size']) == (900, 1600)
    assert (m['model']['bev_encoder']['bev_h'], m['model']['bev_encoder']['bev_w']) == (200, 200)
    assert m['model']['heads']['det']['num_query'] == 900
    assert m['model']['img_backbone']['init_cfg']['type'] == 'Pretrained'


def test_predict_matches_the_contract_and_heads_can_be_left_out():
    torch.manual_seed(0)
    base = shrink(model_section(CONFIGS[0])['model'])
    batch = tiny_batch()
    model = DETECTORS.build(base).eval()
    out = model(batch, mode='predict')
    assert len(out) == 2 and out[1]['sample_token'] == 'tok1'
    r = out[0]
    k = r['boxes'].shape[0]
    assert r['boxes'].shape == (k, 9) and r['scores'].shape == (k,) and r['labels'].dtype == torch.int64
    assert r['attrs'].shape == (k,) and r['map_probs'].shape == (3, 40, 24)
    assert r['trajs'].shape == (k, 6, 12, 2) and r['traj_scores'].shape == (k, 6)
    torch.testing.assert_close(r['traj_scores'].sum(-1), torch.ones(k))
    tensors = model(batch, mode='tensor')
    assert tensors['bev'].shape == (2, 64, 8, 8) and 'motion' not in tensors

    only_map = copy.deepcopy(base)
    only_map['heads'] = dict(map=only_map['heads']['map'])
    model = DETECTORS.build(only_map)
    assert set(model(batch, mode='loss')) == {'map.loss_bce', 'map.loss_dice'}
    assert set(model.eval()(batch, mode='predict')[0]) == {'sample_token', 'map_probs'}

    no_motion = copy.deepcopy(base)
    no_motion['heads']['motion'] = None  # how a child config drops an inherited head
    out = DETECTORS.build(no_motion).eval()(batch, mode='predict')[0]
    assert 'boxes' in out and 'trajs' not in out


def test_task_weights_scale_losses_and_missing_dependency_is_clear():
    torch.manual_seed(0)
    base = shrink(model_section(CONFIGS[0])['model'])
    batch = tiny_batch()
    torch.manual_seed(1)
    ref = DETECTORS.build(base).eval()(batch, mode='loss')
    weighted = copy.deepcopy(base)
    weighted['task_weights']['map'] = 3.0
    torch.manual_seed(1)
    out = DETECTORS.build(weighted).eval()(batch, mode='loss')
    torch.testing.assert_close(out['map.loss_dice'], 3.0 * ref['map.loss_dice'])
    torch.testing.assert_close(out['det.loss_bbox'], ref['det.loss_bbox'])
    orphan = copy.deepcopy(base)
    orphan['heads'].pop('det')
    with pytest.raises(BuildError, match="requires head 'det'"):
        DETECTORS.build(orphan)


@HEADS.register_module(name='HeadsTestCountHead', force=True)
class HeadsTestCountHead(torch.nn.Module):
    """A new task added only by config: regresses the number of GT boxes and reads det's context."""

    requires = ('det',)

    def __init__(self, in_channels):
        super().__init__()
        self.fc = torch.nn.Linear(in_channels, 1)

    def forward(self, bev):
        return self.fc(bev.mean((2, 3)))[:, 0]  # (B,)

    def loss(self, bev, batch, context):
        assert context['det.queries'].shape[0] == bev.shape[0]  # det ran first and shared its outputs
        target = torch.tensor([float(len(b)) for b in batch['gt_boxes']])
        return dict(loss_count=(self(bev) - target).abs().mean(), count_error=(self(bev) - target).abs().mean())

    def predict(self, bev, batch, context):
        return [dict(num_objects=n, num_kept=len(k)) for n, k in zip(self(bev), context['det.keep'])]


def test_a_new_head_needs_no_detector_change():
    torch.manual_seed(0)
    cfg = shrink(model_section(CONFIGS[0])['model'])
    cfg['heads'] = dict(count=dict(type='HeadsTestCountHead', in_channels=64), det=cfg['heads']['det'])
    cfg['task_weights'] = dict(count=2.0)
    model = DETECTORS.build(cfg)
    assert model.head_order == ['det', 'count']  # moved after the head it requires
    batch = tiny_batch()
    losses = model(batch, mode='loss')
    torch.testing.assert_close(losses['count.loss_count'], 2.0 * losses['count.count_error'])  # only 'loss' keys weighted
    out = model.eval()(batch, mode='predict')
    assert out[0]['num_kept'] == out[0]['boxes'].shape[0] and 'num_objects' in out[0]
