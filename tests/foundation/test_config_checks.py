"""Config mistakes caught where they are made: unknown override keys (unless +key=value), keys a
child file sets that no base defines (a warning naming the file), literals that do not parse."""
import glob
import os
import subprocess
import sys
import textwrap
import warnings

import pytest

from bevstack.config import Config, ConfigError, ConfigWarning, parse_cfg_options
from bevstack.config.loading import load_with_bases

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TINY = os.path.join(ROOT, 'configs/quantify/quantify_r18_synthetic_tiny.py')


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return str(path)


def override(cfg, *items):
    cfg.merge_from_dict(parse_cfg_options(items))


def test_unknown_override_keys_are_refused_with_the_closest():
    cfg = Config.fromfile(TINY)
    with pytest.raises(ConfigError, match=r"runner\.max_iter: .*no key 'max_iter' under 'runner' "
                                          r"\(closest: 'max_iters'.*\+runner\.max_iter="):
        override(cfg, 'runner.max_iter=2')
    with pytest.raises(ConfigError, match=r"no key 'trian' under 'data' \(closest: 'train'"):
        override(cfg, 'data.trian.data_root=/x')
    assert cfg.runner == dict(max_epochs=6, max_iters=None)  # nothing was applied
    override(cfg, 'runner.max_iters=2', '+runner.max_iter=3', '+extra.deep.key=1')
    assert cfg.runner == dict(max_epochs=6, max_iters=2, max_iter=3) and cfg.extra.deep.key == 1


def test_list_indices_and_constructor_arguments_still_work():
    cfg = Config.fromfile(TINY)
    override(cfg, 'data.train.pipeline.0.type=LoadX', 'evaluation.metrics.-1.type=M',
             'model.heads.det.num_classes=3', 'data.train.info_path=/i.pkl')
    assert cfg.data.train.pipeline[0].type == 'LoadX' and cfg.evaluation.metrics[2].type == 'M'
    # a type= dict's keys are constructor arguments: the registry checks them when it builds
    assert cfg.model.heads.det.num_classes == 3 and cfg.data.train.info_path == '/i.pkl'
    with pytest.raises(ConfigError, match=r"no key 'img_backbon' under 'model' \(closest: 'img_backbone'"):
        override(cfg, 'model.img_backbon.depth=50')


def test_print_config_refuses_an_unknown_key_with_rc_2():
    proc = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', 'print_config.py'), TINY,
                           '--cfg-options', 'runner.max_iter=2'], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=ROOT))
    assert proc.returncode == 2 and "closest: 'max_iters'" in proc.stderr


def test_child_key_no_base_defines_warns_naming_the_file(tmp_path):
    write(tmp_path / 'base.py', """
        runner = dict(max_epochs=2)
        model = dict(type='Net', depth=50, loss=dict(type='L1'))
        data = dict(train=dict(type='DS'))
    """)
    child = write(tmp_path / 'child.py', """
        _base_ = 'base.py'
        runner = dict(max_iter=5)
        optimzer = dict(lr=1)
        model = dict(width=2, loss=dict(_delete_=True, type='L2', beta=1))
        data = dict(train=dict(root='x'), trian=dict(root='y'))
    """)
    with pytest.warns(ConfigWarning) as record:
        Config.fromfile(child)
    messages = sorted(str(w.message) for w in record)
    assert len(messages) == 3, messages
    assert all(m.startswith(f'{child}: sets ') for m in messages)
    assert "'data.trian'" in messages[0] and "closest: 'train'" in messages[0]
    assert "'optimzer'" in messages[1]
    assert "'runner.max_iter'" in messages[2] and "keys there: ['max_epochs']" in messages[2]


def test_root_configs_and_the_repository_configs_do_not_warn(tmp_path):
    root = write(tmp_path / 'root.py', "anything = dict(new=1)\n")
    paths = [root] + sorted(glob.glob(os.path.join(ROOT, 'configs', '**', '*.py'), recursive=True))
    with warnings.catch_warnings():
        warnings.simplefilter('error', ConfigWarning)
        for path in paths:
            if f'{os.sep}_base_{os.sep}' in path:  # a fragment may refer to keys its experiments give
                load_with_bases(path)
            else:
                Config.fromfile(path, import_custom=False)


@pytest.mark.parametrize('item, key', [('optimizer.lr=[1e-3', 'optimizer.lr'), ('a=[1e-3, 2', 'a'),
                                       ("b='text", 'b'), ('c={x: 1}', 'c'), ('d=1e-3x', 'd'),
                                       ('+e=(1,', '+e')])
def test_a_literal_that_does_not_parse_fails_naming_the_key(item, key):
    with pytest.raises(ConfigError, match=rf"--cfg-options {key.replace('+', '[+]')}: .* looks like a "
                                          r'Python literal but does not parse'):
        parse_cfg_options([item])


def test_plain_strings_and_literals_still_parse():
    assert parse_cfg_options(['work_dir=foo', 'p=./runs/a-1', 'lr=1e-3', 'n=-2', 'q="2024-01"',
                              's=', 'names=[a,b]', 't=None']) == dict(
        work_dir='foo', p='./runs/a-1', lr=1e-3, n=-2, q='2024-01', s='', names=['a', 'b'], t=None)


def test_config_error_is_a_value_error():
    assert issubclass(ConfigError, ValueError)
