"""Unit tests of the engine's parts: sampler, checkpoints, optimizer groups, schedule, losses."""
import math
import os

import numpy as np
import pytest
import torch

import engine_toys  # noqa: F401  (registers the stand-ins)
from bevstack.config import Config, parse_cfg_options
from bevstack.engine import build_model, param_groups
from bevstack.engine.checkpoint import (CheckpointError, get_rng_state, load_checkpoint,
                                        load_model_weights, save_checkpoint, set_rng_state)
from bevstack.engine.optim import build_optimizer
from bevstack.engine.runner import lower_is_better, parse_losses
from bevstack.engine.sampler import EpochSeededDataset, ResumableSampler
from bevstack.engine.schedulers import build_scheduler
from engine_helpers import write_config


def test_sampler_resume_skips_consumed_and_shards_cover_the_epoch():
    full = list(ResumableSampler(10, seed=3))
    s = ResumableSampler(10, seed=3)
    s.set_epoch(0, start=4)
    assert list(s) == full[4:] and len(s) == 6
    s.set_epoch(1)
    assert [i for _, i in s] != [i for _, i in full]  # a new order each epoch
    shards = [list(ResumableSampler(10, seed=3, num_replicas=3, rank=r)) for r in range(3)]
    assert {len(x) for x in shards} == {4}  # padded to equal length
    assert {i for x in shards for _, i in x} == set(range(10))
    evals = [list(ResumableSampler(10, shuffle=False, num_replicas=3, rank=r, pad=False))
             for r in range(3)]
    assert sorted(i for x in evals for _, i in x) == list(range(10))  # each sample exactly once


def test_epoch_seeded_dataset_repeats_augmentation_and_keeps_caller_rng():
    ds = EpochSeededDataset(engine_toys.ToyBEVDataset(num_samples=4), seed=7)
    torch.manual_seed(0)
    before = torch.get_rng_state()
    a, b = ds[(2, 1)]['img'], ds[(2, 1)]['img']
    assert torch.equal(a, b) and not torch.equal(a, ds[(3, 1)]['img'])
    assert torch.equal(torch.get_rng_state(), before)


def test_checkpoint_roundtrip_is_weights_only_and_restores_rng(tmp_path):
    torch.manual_seed(1)
    np.random.seed(1)
    state = dict(state_dict={'w': torch.ones(2)}, rng=get_rng_state(), meta=dict(config='x = 1'))
    path = str(tmp_path / 'latest.pth')
    save_checkpoint(state, path)
    ref = (torch.rand(3), np.random.rand(3))
    loaded = torch.load(path, weights_only=True)  # plain data only
    set_rng_state(loaded['rng'])
    assert torch.equal(torch.rand(3), ref[0]) and np.array_equal(np.random.rand(3), ref[1])


def test_a_failing_write_leaves_latest_intact(tmp_path, monkeypatch):
    path = str(tmp_path / 'latest.pth')
    save_checkpoint(dict(state_dict={'w': torch.zeros(3)}), path)
    real_save = torch.save

    def broken_save(obj, f, *a, **k):
        f.write(b'partial bytes')
        raise OSError('disk full')
    monkeypatch.setattr(torch, 'save', broken_save)
    with pytest.raises(OSError, match='disk full'):
        save_checkpoint(dict(state_dict={'w': torch.ones(3)}), path)
    monkeypatch.setattr(torch, 'save', real_save)
    assert torch.equal(load_checkpoint(path)['state_dict']['w'], torch.zeros(3))
    assert os.listdir(tmp_path) == ['latest.pth']  # no temp file left behind


def test_checkpoint_from_another_config_lists_the_keys():
    model = engine_toys.ToyBEVDetector(embed_dims=8)
    other = engine_toys.ToyBEVDetector(embed_dims=4).state_dict()
    other['extra.weight'] = torch.zeros(1)
    del other['temperature']
    with pytest.raises(CheckpointError) as err:
        load_model_weights(model, dict(state_dict=other), source='other.pth')
    text = str(err.value)
    assert 'missing keys' in text and 'temperature' in text
    assert 'unexpected keys' in text and 'extra.weight' in text
    assert 'shape mismatches' in text and 'img_backbone.weight: checkpoint (4, 3, 3, 3)' in text
    report = load_model_weights(model, dict(state_dict=other), strict=False)
    assert report['missing'] == ['temperature']


def test_param_groups_apply_lr_mult_and_decay_exemptions():
    model = engine_toys.ToyBEVDetector()
    groups = param_groups(model, lr=1.0, weight_decay=0.1,
                          paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
    by_name = {n: (g['lr'], g['weight_decay']) for g in groups for n in g['param_names']}
    assert by_name['img_backbone.weight'] == pytest.approx((0.1, 0.1))
    assert by_name['img_backbone.bias'] == pytest.approx((0.1, 0.0))
    assert by_name['norm.weight'] == (1.0, 0.0) and by_name['temperature'] == (1.0, 0.0)
    assert by_name['box_head.weight'] == (1.0, 0.1) and by_name['box_head.bias'] == (1.0, 0.0)
    with pytest.raises(KeyError, match='match no trainable'):
        param_groups(model, 1.0, 0.1, dict(custom_keys={'no_such_module': dict(lr_mult=0.1)}))


def test_cosine_schedule_warms_up_linearly_then_anneals_with_lr_mult():
    model = engine_toys.ToyBEVDetector()
    opt = build_optimizer(model, dict(type='AdamW', lr=1.0, weight_decay=0.0, paramwise_cfg=dict(
        custom_keys={'img_backbone': dict(lr_mult=0.1)})))
    sched = build_scheduler(opt, dict(policy='cosine', warmup_iters=4, warmup_ratio=0.2,
                                      min_lr_ratio=0.0), total_iters=20)
    lrs = []
    for _ in range(21):
        lrs.append({g['lr_mult']: g['lr'] for g in opt.param_groups})
        sched.step()
    cos = lambda t: 0.5 * (1 + math.cos(math.pi * t / 20))  # noqa: E731
    assert lrs[0][1.0] == pytest.approx(0.2 * cos(0))
    assert lrs[2][1.0] == pytest.approx((0.2 + 0.8 * 2 / 4) * cos(2))
    assert lrs[10][1.0] == pytest.approx(0.5) and lrs[10][0.1] == pytest.approx(0.05)
    assert lrs[20][1.0] == pytest.approx(0.0, abs=1e-12)
    again = build_scheduler(opt, dict(policy='cosine', warmup_iters=4, warmup_ratio=0.2,
                                      min_lr_ratio=0.0), total_iters=20)
    again.load_state_dict(dict(last_iter=10))
    assert opt.param_groups[0]['lr'] in (pytest.approx(0.5), pytest.approx(0.05))


def test_parse_losses_sums_only_loss_terms():
    total, terms = parse_losses({'det.loss_cls': torch.tensor(1.0), 'map.loss_dice': torch.tensor(2.0),
                                 'det.num_gt': torch.tensor(9.0)})
    assert float(total) == 3.0 and sorted(terms) == ['det.loss_cls', 'map.loss_dice']
    with pytest.raises(KeyError, match='no key containing'):
        parse_losses({'acc': torch.tensor(1.0)})
    assert lower_is_better('motion/minADE') and not lower_is_better('det/NDS')


def test_cfg_options_reach_the_built_model(tmp_path):
    cfg = Config.fromfile(write_config(tmp_path))
    cfg.merge_from_dict(parse_cfg_options(['model.embed_dims=5', 'model.num_queries=3']))
    model = build_model(cfg.model)
    assert model.img_backbone.out_channels == 5 and model.box_head.out_features == 27


def test_demo_verdict_needs_every_bar():
    import importlib.util
    from engine_helpers import ROOT
    spec = importlib.util.spec_from_file_location('demo', os.path.join(ROOT, 'tools', 'demo.py'))
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    good = {'det/mAP': 0.25, 'det/NDS': 0.35, 'map/mIoU': 0.4, 'motion/minADE': 0.7,
            'motion/minADE_zero_motion': 1.0}
    assert demo.check_targets(good)[1]
    assert not demo.check_targets(dict(good, **{'det/NDS': 0.3}))[1]
    assert not demo.check_targets(dict(good, **{'motion/minADE': 0.9}))[1]
    assert not demo.check_targets(dict(good, **{'det/mAP': 0.1}))[1]
    assert not demo.check_targets({k: v for k, v in good.items() if k != 'map/mIoU'})[1]


def test_demo_eta_counts_test_and_pictures(capsys):
    import importlib.util
    from engine_helpers import ROOT
    spec = importlib.util.spec_from_file_location('demo', os.path.join(ROOT, 'tools', 'demo.py'))
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    eta = demo.EtaPrinter(t_start=__import__('time').time())
    eta('epoch 1 iter 20/100 lr 1e-3 loss 3.0 time 1.0s data 0.1s mem 900MB eta 1.3min\n')
    assert capsys.readouterr().out == ''  # not before 30 iterations
    eta('epoch 1 iter 30/100 lr 1e-3 loss 3.0 time 1.0s data 0.1s mem 900MB eta 1.2min\n')
    eta('epoch 1 iter 40/100 lr 1e-3 loss 3.0 time 1.0s data 0.1s mem 900MB eta 1.0min\n')
    out = capsys.readouterr().out
    assert out.count('ETA') == 1 and f'training 1.2 more, then ~{demo.AFTER_TRAIN_S / 60:.1f}' in out
    eta('epoch 1 iter 50/100 lr 1e-3 loss 3.0 time 1.0s data 0.1s mem 900MB eta 0.8min\n')
    assert 'training 0.8 more' in capsys.readouterr().out  # the half-way estimate


def test_onednn_isa_cap_turns_native_bf16_off(monkeypatch):
    import torch
    from bevstack.models.utils import precision
    monkeypatch.setattr(precision, '_cpu_flags', lambda: (True, True, True))  # an AMX host
    monkeypatch.setenv('ONEDNN_MAX_CPU_ISA', 'AVX2')
    assert not precision.bf16_native(torch.device('cpu'))
    monkeypatch.setenv('ONEDNN_MAX_CPU_ISA', 'AVX512_CORE_AMX')
    assert precision.bf16_native(torch.device('cpu')) == torch.backends.mkldnn.is_available()
    if torch.backends.cpu.get_cpu_capability() == 'AVX2':
        assert precision.cpu_class().startswith('avx2 (emulated on amx_bf16')


def test_logger_bar_and_records(tmp_path, capsys):
    import json
    from bevstack.engine.logger import RunLogger
    log = RunLogger(str(tmp_path), total_iters=3, use_tqdm=True)
    log.start_bar(0)
    for i in range(3):
        log.update_bar(loss=1.0 / (i + 1), lr=1e-3)
        log.record(dict(mode='train', iter=i + 1, loss=float('nan') if i == 2 else 1.0), i + 1)
    log.info('a line above the bar')
    log.close()
    lines = [json.loads(x) for x in (tmp_path / 'metrics.jsonl').read_text().splitlines()]
    assert [r['iter'] for r in lines] == [1, 2, 3] and lines[2]['loss'] == 'nan'  # strict JSON
    assert 'a line above the bar' in (tmp_path / 'log.txt').read_text()
    assert '3/3' in capsys.readouterr().err  # tqdm's bar


def test_demo_names_how_an_existing_world_differs_from_its_own(tmp_path):
    import importlib.util
    import json
    from engine_helpers import ROOT
    spec = importlib.util.spec_from_file_location('demo', os.path.join(ROOT, 'tools', 'demo.py'))
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    assert 'is missing' in demo.world_mismatch(str(tmp_path))[0]
    world = dict(scenes=['s'] * 10, samples_per_scene=30, image_size=[352, 192], seed=0, agents_per_scene=50,
                 version='v1.0-mini')
    (tmp_path / 'synthetic_world.json').write_text(json.dumps(world))
    assert demo.world_mismatch(str(tmp_path)) == []
    (tmp_path / 'synthetic_world.json').write_text(json.dumps(dict(world, agents_per_scene=100, image_size=[800, 450])))
    assert demo.world_mismatch(str(tmp_path)) == ['image_size: [800, 450] vs [352, 192]', 'agents_per_scene: 100 vs 50']


def test_demo_log_keeps_each_progress_bar_once(tmp_path, capsys):
    """tools/demo.py tees a step's output: the terminal gets the '\\r' redraws, the log the last state."""
    import importlib.util
    import sys
    from engine_helpers import ROOT
    spec = importlib.util.spec_from_file_location('demo', os.path.join(ROOT, 'tools', 'demo.py'))
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    log = tmp_path / 'demo_log.txt'
    script = "import sys; sys.stdout.write('\\rbar 1/3\\rbar 2/3\\rbar 3/3\\ndone\\n')"
    demo.run([sys.executable, '-c', script], str(log))
    assert log.read_text() == 'bar 3/3\ndone\n'
    assert '\rbar 1/3\rbar 2/3\rbar 3/3\ndone\n' in capsys.readouterr().out
    with pytest.raises(SystemExit, match='step failed'):
        demo.run([sys.executable, '-c', 'raise SystemExit(3)'], str(log))
