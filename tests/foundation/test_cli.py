"""bevstack.cli: the one error path of every tool (message + rc 2, a bug keeps its traceback, rc 1)."""
import os
import subprocess
import sys

import pytest

from bevstack.cli import is_user_error
from bevstack.datasets.errors import DataError
from bevstack.registry import BuildError, Registry

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

SCRIPT = """
import sys
import argparse
from bevstack.cli import add_debug_flag, run, tool_main
from bevstack.errors import BevstackError


class SampleLoadError(BevstackError):  # stands in for the dataset's own (imports stay light)
    def __init__(self, message, token, path):
        super().__init__(message)

@tool_main
def main(argv=None):
    p = add_debug_flag(argparse.ArgumentParser())
    p.add_argument('what')
    args = p.parse_args(argv)
    if args.what == 'bad-input':
        raise SampleLoadError('image file samples/CAM_FRONT/x.jpg of sample tok-9 is a truncated JPEG',
                              'tok-9', 'samples/CAM_FRONT/x.jpg')
    if args.what == 'bug':
        return {}['no such key']
    return 0

run(main)
"""


def _run(tmp_path, *args, debug_env=None):
    script = tmp_path / 'tool.py'
    script.write_text(SCRIPT)
    env = dict(os.environ, PYTHONPATH=ROOT)
    env.pop('BEVSTACK_DEBUG', None)
    if debug_env:
        env['BEVSTACK_DEBUG'] = debug_env
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True,
                          env=env, timeout=60)


def test_bad_input_prints_the_message_alone_and_exits_2(tmp_path):
    proc = _run(tmp_path, 'bad-input')
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == ('error: image file samples/CAM_FRONT/x.jpg of sample tok-9 is a '
                                   'truncated JPEG')
    assert 'Traceback' not in proc.stderr


@pytest.mark.parametrize('how', ['flag', 'env'])
def test_debug_adds_the_traceback_and_keeps_rc_2(tmp_path, how):
    proc = _run(tmp_path, 'bad-input', '--debug') if how == 'flag' else _run(tmp_path, 'bad-input', debug_env='1')
    assert proc.returncode == 2
    assert 'Traceback' in proc.stderr and 'SampleLoadError' in proc.stderr
    assert proc.stderr.rstrip().endswith('is a truncated JPEG')


def test_a_bug_keeps_its_traceback_and_exits_1(tmp_path):
    proc = _run(tmp_path, 'bug')
    assert proc.returncode == 1
    assert 'Traceback' in proc.stderr and "KeyError: 'no such key'" in proc.stderr
    assert _run(tmp_path, 'fine').returncode == 0


class _Takes:
    def __init__(self, size=1):
        if size < 0:
            raise ValueError('size must be >= 0')
        self.ratio = 1 / size  # size=0: a ZeroDivisionError, a bug of this class


def _build_error(**cfg):
    reg = Registry('thing')
    reg.register_module(module=_Takes)
    with pytest.raises(BuildError) as info:
        reg.build(dict(type='_Takes', **cfg))
    return info.value


def test_build_errors_are_bad_input_unless_the_constructor_has_a_bug():
    assert is_user_error(_build_error(sise=3))  # wrong argument name
    assert is_user_error(_build_error(size=-1))  # the component refused the value
    assert not is_user_error(_build_error(size=0))  # the constructor's own bug
    reg = Registry('thing')
    with pytest.raises(KeyError) as info:
        reg.build(dict(type='Misspelled'))
    assert is_user_error(info.value) and "'Misspelled' is not registered" in str(info.value)
    assert is_user_error(DataError('x')) and not is_user_error(RuntimeError('x'))
