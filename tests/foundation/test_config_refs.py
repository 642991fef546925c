"""ref('key') / ref('_base_.key'): resolved after the merge, overrides flow to every consumer,
edits of a base's list, errors naming the file, the key and the closest names."""
import os
import subprocess
import sys
import textwrap

import pytest

from bevstack.config import Config, ConfigError, parse_cfg_options

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, 'configs/quantify/quantify_r18_synthetic_tiny.py')
TEMPORAL = os.path.join(ROOT, 'configs/quantify/quantify_r18_synthetic_tiny_temporal.py')
R50_TEMPORAL = os.path.join(ROOT, 'configs/quantify/quantify_r50_nuscenes_temporal.py')
IMPORT = 'from bevstack.config import ref\n'


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(IMPORT + textwrap.dedent(text))
    return str(path)


def pc_ranges(cfg):
    model = cfg.model
    enc = model.bev_encoder.get('spatial', model.bev_encoder)
    return [enc.pc_range] + [model.heads[h].pc_range for h in ('det', 'map', 'motion')]


@pytest.mark.parametrize('path', [TINY, TEMPORAL, R50_TEMPORAL])
def test_one_pc_range_override_reaches_every_consumer(path):
    cfg = Config.fromfile(path)
    assert all(r == cfg.pc_range for r in pc_ranges(cfg))
    cfg.merge_from_dict(parse_cfg_options(['pc_range=(-40.0,-40.0,-2.0,40.0,40.0,2.0)']))
    assert pc_ranges(cfg) == [(-40.0, -40.0, -2.0, 40.0, 40.0, 2.0)] * 4


def test_temporal_spatial_encoder_is_the_base_encoder():
    single, temporal = Config.fromfile(TINY), Config.fromfile(TEMPORAL)
    assert temporal.model.bev_encoder.spatial == single.model.bev_encoder
    assert temporal.model.bev_encoder.type == 'TemporalBEVEncoder'


def test_dataset_values_written_once_reach_both_pipelines_and_splits():
    cfg = Config.fromfile(TINY)
    data = cfg.data
    resize = data.train.pipeline[1]
    assert resize == dict(type='ResizeCropFlipImage', final_size=(128, 224), scale_range=(1.0, 1.05),
                          crop_x_range=(0.0, 1.0), crop_y_range=(0.9, 1.0), flip_prob=0.0)
    assert data.train.pipeline[2] == dict(type='PhotometricDistortion', prob=0.3)
    assert data.val.pipeline == data.test.pipeline == cfg.test_pipeline
    assert data.val.pipeline[1].final_size == (128, 224)
    raster = dict(type='MapRasterizer', bev_range=(-30.0, -15.0, 30.0, 15.0), resolution=0.3,
                  classes=('divider', 'ped_crossing', 'boundary'), thickness=2)
    assert data.train.pipeline[7] == data.val.pipeline[5] == raster
    assert [data[s].data_root for s in ('train', 'val', 'test')] == ['data/synthetic'] * 3
    assert [data[s].split for s in ('train', 'val', 'test')] == ['mini_train', 'mini_val', 'mini_val']
    cfg.merge_from_dict(parse_cfg_options(['img_size=(64,112)', 'data_root=/tmp/w']))
    assert {cfg.data[s].pipeline[1].final_size for s in ('train', 'val', 'test')} == {(64, 112)}
    assert {cfg.data[s].data_root for s in ('train', 'val', 'test')} == {'/tmp/w'}


def test_override_through_a_reference_changes_that_place_only():
    cfg = Config.fromfile(TINY)
    cfg.merge_from_dict(parse_cfg_options(['data.train.pipeline.1.final_size=(64,112)']))
    assert cfg.data.train.pipeline[1].final_size == (64, 112)
    assert cfg.data.val.pipeline[1].final_size == (128, 224) == cfg.img_size
    cfg.merge_from_dict(parse_cfg_options(['img_size=(32,64)']))  # train's step is its own now
    assert cfg.data.train.pipeline[1].final_size == (64, 112)
    assert cfg.data.val.pipeline[1].final_size == (32, 64)
    cfg.data.val.split = 'edited'  # a direct edit survives a later override
    cfg.merge_from_dict({'data.test.split': 'x'})
    assert cfg.data.val.split == 'edited' and cfg.data.test.split == 'x'


def test_base_list_edit_by_type_and_index(tmp_path):
    write(tmp_path / 'base.py', """
        size = 4
        whole = None
        pipe = [dict(type='Load'), dict(type='Resize', size=ref('size'), keep=True), dict(type='Pack')]
    """)
    child = write(tmp_path / 'child.py', """
        _base_ = 'base.py'
        size = 8
        pipe = ref('_base_.pipe').edit({'Resize': dict(keep=False), -1: dict(type='Pack2')})
        whole = ref('_base_.pipe').edit({1: dict(_delete_=True, type='Crop')})
    """)
    cfg = Config.fromfile(child)
    assert cfg.pipe == [dict(type='Load'), dict(type='Resize', size=8, keep=False), dict(type='Pack2')]
    assert cfg.whole[1] == dict(type='Crop')


def test_base_list_step_removed_and_inserted(tmp_path):
    write(tmp_path / 'base.py', """
        pipe = [dict(type='Load'), dict(type='Aug', p=1), dict(type='Pack')]
        dropped = added = n = None
    """)
    child = write(tmp_path / 'child.py', """
        _base_ = 'base.py'
        dropped = ref('_base_.pipe').edit({'Aug': None, 'Pack': dict(keys=2)})
        added = ref('_base_.pipe').insert(dict(type='Paste', n=ref('n')), after='Load').insert(dict(type='End'), before=-1)
        n = 3
    """)
    cfg = Config.fromfile(child)
    assert cfg.dropped == [dict(type='Load'), dict(type='Pack', keys=2)]
    assert [s['type'] for s in cfg.added] == ['Load', 'Paste', 'Aug', 'End', 'Pack']
    assert cfg.added[1].n == 3 and cfg.pipe[1] == dict(type='Aug', p=1)
    on_dict = write(tmp_path / 'on_dict.py', "d = dict(a=1)\ne = ref('d').insert(dict(type='X'), after='a')\n")
    with pytest.raises(ConfigError, match=r"on_dict\.py: ref\('d'\): \.insert\(\) needs a list, the value is a dict"):
        Config.fromfile(on_dict)
    both = write(tmp_path / 'both.py', "p = [dict(type='A')]\nq = ref('p').insert(dict(type='B'), before='A', after='A')\n")
    with pytest.raises(ConfigError, match=r"exactly one of before= and after="):
        Config.fromfile(both)


def test_missing_key_names_the_file_the_key_and_the_closest(tmp_path):
    write(tmp_path / 'base.py', "model = dict(encoder=dict(pc_range=(1, 2)))\n")
    bad = write(tmp_path / 'bad.py', """
        _base_ = 'base.py'
        model = dict(encoder=dict(pc_range=ref('model.encoder.pc_rang')))
    """)
    with pytest.raises(ConfigError, match=r"bad\.py: ref\('model\.encoder\.pc_rang'\): no key "
                                          r"'pc_rang' under 'model\.encoder' \(closest: 'pc_range'\)"):
        Config.fromfile(bad)
    bad_base = write(tmp_path / 'bad_base.py', """
        _base_ = 'base.py'
        model = ref('_base_.model.encodr')
    """)
    with pytest.raises(ConfigError, match=r"bad_base\.py: ref\('_base_\.model\.encodr'\): no key "
                                          r"'encodr' under 'model' \(closest: 'encoder'\)"):
        Config.fromfile(bad_base)


def test_reference_cycle_and_bad_edit_are_errors(tmp_path):
    cyc = write(tmp_path / 'cyc.py', "a = ref('b')\nb = dict(c=ref('a'))\n")
    with pytest.raises(ConfigError, match=r"cyc\.py: ref\('a'\): reference cycle a -> b -> a|"
                                          r"cyc\.py: ref\('b'\): reference cycle b -> a -> b"):
        Config.fromfile(cyc)
    two = write(tmp_path / 'two.py', """
        pipe = [dict(type='A'), dict(type='A')]
        other = ref('pipe').edit({'A': dict(x=1)})
    """)
    with pytest.raises(ConfigError, match=r"matches 2 items \(use an index: \[0, 1\]\)"):
        Config.fromfile(two)


def test_print_config_shows_resolved_values_and_the_references():
    proc = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'print_config.py'), TINY,
                           '--refs', '--cfg-options', 'pc_range=[-40,-40,-1,40,40,3]'],
                          capture_output=True, text=True, check=True, env=dict(os.environ, PYTHONPATH=ROOT))
    body, refs = proc.stdout.split('# references:')
    assert 'ref(' not in body and body.count("'pc_range': [-40, -40, -1, 40, 40, 3]") == 4
    assert "#   model.heads.det.pc_range = ref('pc_range')" in refs
