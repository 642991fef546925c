"""Config: _base_ chains, _delete_, --cfg-options, dump/reload, errors, custom_imports."""
import sys
import textwrap

import pytest

from bevstack.config import Config, ConfigDict, ConfigError, parse_cfg_options


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


@pytest.fixture()
def chain(tmp_path):
    write(tmp_path / '_base_/models/net.py', """
        model = dict(type='Net', backbone=dict(type='ResNet', depth=50, out_indices=(1, 2, 3)),
                     head=dict(type='Head', num_classes=10, loss=dict(type='Focal', gamma=2.0)))
        lr = 1e-4
    """)
    write(tmp_path / '_base_/datasets/data.py', """
        data = dict(train=dict(type='DS', pipeline=[dict(type='Load'), dict(type='Resize', scale=0.5)]))
        size = 64
    """)
    write(tmp_path / '_base_/mid.py', """
        _base_ = ['models/net.py', 'datasets/data.py']
        model = dict(backbone=dict(depth=101))
        size = 128
    """)
    return write(tmp_path / 'exp.py', """
        import math
        _base_ = '_base_/mid.py'
        model = dict(head=dict(loss=dict(_delete_=True, type='L1')))
        lr = 2e-4 * math.sqrt(4)
        _private = 1
        def helper():
            return 1
    """)


def test_base_chain_merges_bases_first(chain):
    cfg = Config.fromfile(str(chain))
    assert cfg.model.backbone.depth == 101          # 2 levels of _base_
    assert cfg.model.backbone.out_indices == (1, 2, 3)
    assert cfg.model.head.num_classes == 10
    assert cfg.model.head.loss == {'type': 'L1'}     # _delete_ replaced, gamma gone
    assert cfg.size == 128 and cfg.data.train.pipeline[1].scale == 0.5
    assert cfg.lr == pytest.approx(4e-4)
    assert 'math' not in cfg and 'helper' not in cfg and '_private' not in cfg
    assert '_base_' not in cfg
    assert isinstance(cfg.model.head, ConfigDict)
    assert cfg.model.head.loss.cfg_path == 'model.head.loss'
    assert cfg.data.train.pipeline[1].cfg_path == 'data.train.pipeline.1'


def test_merge_from_dict_with_list_indices_and_types(chain):
    cfg = Config.fromfile(str(chain))
    cfg.merge_from_dict(parse_cfg_options([
        'model.backbone.depth=18', 'data.train.pipeline.0.type=LoadMultiView',
        'model.head.num_classes=3', 'lr=1e-3', 'model.backbone.frozen=True',
        'model.backbone.out_indices=(0,1)', 'model.head.names=[a,b]', 'model.head.extra=None',
        "model.head.tag='x y'", 'data.train.pipeline.-1.scale=0.25', '+new.key=hello']))
    assert cfg.model.backbone.depth == 18 and isinstance(cfg.model.backbone.depth, int)
    assert cfg.data.train.pipeline[0].type == 'LoadMultiView'
    assert cfg.lr == 1e-3 and cfg.model.backbone.frozen is True
    assert cfg.model.backbone.out_indices == (0, 1)
    assert cfg.model.head.names == ['a', 'b'] and cfg.model.head.extra is None
    assert cfg.model.head.tag == 'x y'
    assert cfg.data.train.pipeline[1].scale == 0.25
    assert cfg.new.key == 'hello' and cfg.new.cfg_path == 'new'


def test_cfg_options_errors(chain):
    cfg = Config.fromfile(str(chain))
    with pytest.raises(ConfigError, match='key=value'):
        parse_cfg_options(['model.depth'])
    with pytest.raises(ConfigError, match='out of range'):
        cfg.merge_from_dict({'data.train.pipeline.5.type': 'X'})
    with pytest.raises(ConfigError, match='use an integer'):
        cfg.merge_from_dict({'data.train.pipeline.first.type': 'X'})


def test_dump_reload_equal(chain, tmp_path):
    cfg = Config.fromfile(str(chain))
    cfg.merge_from_dict({'model.backbone.depth': 34, '+flag': None, '+pair': (1, 'a')})
    out = tmp_path / 'dumped' / 'config.py'
    cfg.dump(str(out))
    again = Config.fromfile(str(out))
    assert again.to_dict() == cfg.to_dict()
    assert 'model = ' in cfg.pretty_text


def test_base_cycle_and_missing_base_name_the_chain(tmp_path):
    a = write(tmp_path / 'a.py', "_base_ = 'b.py'\nx = 1\n")
    write(tmp_path / 'b.py', "_base_ = ['a.py']\ny = 2\n")
    with pytest.raises(ConfigError, match=r'_base_ cycle.*a\.py -> .*b\.py -> .*a\.py'):
        Config.fromfile(str(a))
    c = write(tmp_path / 'c.py', "_base_ = 'nope/base.py'\n")
    with pytest.raises(ConfigError, match=r'config file not found: .*nope/base\.py '
                                          r'\(included via .*c\.py\)'):
        Config.fromfile(str(c))


def test_syntax_and_runtime_errors_report_file_and_line(tmp_path):
    bad = write(tmp_path / 'bad.py', "x = 1\ny = dict(a=1,,)\n")
    with pytest.raises(ConfigError, match=r'syntax error in config file .*bad\.py, line 2'):
        Config.fromfile(str(bad))
    boom = write(tmp_path / 'boom.py', "x = 1\n\ny = undefined_name + 1\n")
    with pytest.raises(ConfigError, match=r'boom\.py, line 3: NameError'):
        Config.fromfile(str(boom))


def test_custom_imports_registers_user_module(tmp_path, monkeypatch):
    pkg = tmp_path / 'userpkg'
    write(pkg / '__init__.py', '')
    write(pkg / 'my_head.py', """
        from bevstack.registry import HEADS

        @HEADS.register_module(force=True)
        class MyCfgTestHead:
            def __init__(self, channels):
                self.channels = channels
    """)
    cfg_file = write(tmp_path / 'exp.py', """
        custom_imports = dict(imports=['userpkg.my_head'], allow_failed_imports=False)
        model = dict(type='MyCfgTestHead', channels=7)
    """)
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = Config.fromfile(str(cfg_file))
    from bevstack.registry import MODELS
    assert MODELS.build(cfg.model).channels == 7
    sys.modules.pop('userpkg.my_head', None)


def test_failed_custom_import_names_module(tmp_path, monkeypatch):
    write(tmp_path / 'brokenmod.py', "raise RuntimeError('kaputt')\n")
    cfg_file = write(tmp_path / 'exp.py', "custom_imports = dict(imports=['brokenmod'])\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ImportError, match=r"could not import 'brokenmod': RuntimeError: kaputt"):
        Config.fromfile(str(cfg_file))
    missing = write(tmp_path / 'exp2.py', "custom_imports = dict(imports=['no_such_mod_xyz'], "
                                           "allow_failed_imports=True)\n")
    with pytest.warns(UserWarning, match='no_such_mod_xyz'):
        Config.fromfile(str(missing))


def test_parse_nested_bare_lists():
    opts = parse_cfg_options(['a=[x,[1,y]]', 'b=(1,c)', 'c=1,2', 'd=path/to/file.pth', 'e=true'])
    assert opts == {'a': ['x', [1, 'y']], 'b': (1, 'c'), 'c': (1, 2), 'd': 'path/to/file.pth',
                    'e': True}
