"""Every tool on one bad input of each kind: rc 2, the message names the file / key / token, no traceback."""
import os
import shutil

import pytest
import torch

from engine_helpers import call_tool, run_tool, write_config

from bevstack.engine.checkpoint import save_checkpoint

NUSC_DATA = """
data['{split}'] = dict(type='NuScenesDataset', data_root={root!r}, version='v1.0-mini', split='mini_train',
                       info_path={info!r}, pipeline=[dict(type='LoadMultiViewImages')], test_mode={test})
"""


def _toy_checkpoint(tmp_path):
    import engine_toys
    path = str(tmp_path / 'toy.pth')
    save_checkpoint({'state_dict': engine_toys.ToyBEVDetector(embed_dims=8).state_dict()}, path)
    return path


def _err(capsys):
    err = capsys.readouterr().err
    assert 'Traceback' not in err, err
    return err


def test_train_misspelled_type_exits_2_with_the_close_name_and_no_traceback(tmp_path):
    cfg = write_config(tmp_path, extra="model['type'] = 'ToyBEVDetektor'\n")
    proc = run_tool('train.py', cfg, '--work-dir', tmp_path / 'wd', check=False)
    assert proc.returncode == 2, proc.stderr
    assert "'ToyBEVDetektor' is not registered" in proc.stderr and "'ToyBEVDetector'" in proc.stderr
    assert 'Traceback' not in proc.stderr


def test_train_wrong_constructor_argument_exits_2_naming_it(tmp_path, capsys):
    cfg = write_config(tmp_path, extra="model['embed_dim'] = 8\n")
    assert call_tool('train', cfg, '--work-dir', tmp_path / 'wd') == 2
    err = _err(capsys)
    assert "unexpected keyword argument 'embed_dim'" in err and "config path 'model'" in err


def test_test_refuses_skip_bad_samples_in_test_mode_with_rc_2(tmp_path, capsys):
    extra = "data['test'] = dict(type='NuScenesDataset', data_root='/nowhere', test_mode=True, " \
            "skip_bad_samples=True)\n"
    cfg = write_config(tmp_path, extra=extra)
    assert call_tool('test', cfg, _toy_checkpoint(tmp_path), '--work-dir', tmp_path / 't') == 2
    err = _err(capsys)
    assert 'skip_bad_samples=True is refused in test_mode' in err and 'data.test' in err


@pytest.fixture
def cut_image_world(synthetic_root, tmp_path):
    """(root, info cache, token, file) of a world copy whose first mini_train CAM_FRONT JPEG is cut."""
    from bevstack.datasets.info_cache import create_info_cache, load_info_cache
    root = tmp_path / 'world'
    shutil.copytree(synthetic_root, root, ignore=shutil.ignore_patterns('*.npz'))
    info = create_info_cache(str(root), 'v1.0-mini', verbose=False)
    rec = sorted(load_info_cache(info)[0], key=lambda r: (r['scene_name'], r['timestamp']))[0]
    path = root / rec['cams']['CAM_FRONT']['data_path']
    path.write_bytes(path.read_bytes()[:int(path.stat().st_size * 0.7)])
    return str(root), info, rec['token'], rec['cams']['CAM_FRONT']['data_path']


def test_train_and_test_on_a_cut_image_exit_2_naming_file_and_token(tmp_path, capsys, cut_image_world):
    root, info, token, rel = cut_image_world
    train_cfg = write_config(tmp_path, name='train.py', workers=0, batch=12,
                             extra=NUSC_DATA.format(split='train', root=root, info=info, test=False))
    assert call_tool('train', train_cfg, '--work-dir', tmp_path / 'wd') == 2
    err = _err(capsys)
    assert rel in err and token in err and 'truncated JPEG' in err
    test_cfg = write_config(tmp_path, name='test.py',
                            extra=NUSC_DATA.format(split='test', root=root, info=info, test=True))
    assert call_tool('test', test_cfg, _toy_checkpoint(tmp_path), '--work-dir', tmp_path / 't') == 2
    err = _err(capsys)
    assert rel in err and token in err and 'truncated JPEG' in err


def test_create_data_on_a_bad_root_or_a_cut_table_exits_2(tmp_path, capsys, synthetic_root):
    assert call_tool('create_data', 'nuscenes', '--dataroot', tmp_path / 'none', '--version', 'v1.0-mini') == 2
    assert f'no nuScenes tables at {tmp_path / "none"}' in _err(capsys)
    root = tmp_path / 'tables'
    shutil.copytree(os.path.join(synthetic_root, 'v1.0-mini'), root / 'v1.0-mini')
    table = root / 'v1.0-mini' / 'sample_data.json'
    table.write_bytes(table.read_bytes()[:988])
    assert call_tool('create_data', 'nuscenes', '--dataroot', root, '--version', 'v1.0-mini') == 2
    err = _err(capsys)
    assert f'{table} is not valid JSON (988 bytes' in err
    assert 'tools/create_data.py synthetic' in err and 're-download v1.0-mini' in err


def test_the_other_tools_exit_2_on_bad_input_naming_it(tmp_path, capsys):
    missing = str(tmp_path / 'missing.py')
    for tool in ('print_config', 'benchmark', 'benchmark_train_step'):
        assert call_tool(tool, missing) == 2, tool
        assert missing in _err(capsys), tool
    cfg = write_config(tmp_path)
    ckpt = str(tmp_path / 'none.pth')
    assert call_tool('visualize', cfg, ckpt, '--out-dir', tmp_path / 'vis') == 2
    assert f'checkpoint not found: {ckpt}' in _err(capsys)
    assert call_tool('evaluate', '--det-results', 'r.json') == 2
    assert '--det-results needs --dataroot' in _err(capsys)
    result = str(tmp_path / 'results_nusc.json')
    assert call_tool('eval_nuscenes', result, '--dataroot', tmp_path, '--output-dir', tmp_path / 'o') == 2
    assert f'{tmp_path}/v1.0-trainval/scene.json is missing' in _err(capsys)


def test_every_tool_help_describes_each_argument_with_an_example(monkeypatch, capsys):
    import argparse
    seen = {}

    def capture(self, args=None, namespace=None):
        seen['parser'] = self
        raise SystemExit(0)
    monkeypatch.setattr(argparse.ArgumentParser, 'parse_args', capture)
    tools = ('train', 'test', 'create_data', 'eval_nuscenes', 'evaluate', 'visualize', 'benchmark',
             'benchmark_eval', 'benchmark_train_step', 'demo', 'print_config', 'export', 'benchmark_deploy',
             'compare_test_outputs', 'gpu_check', 'create_bev_labels', 'drivable_demo')
    for tool in tools:
        with pytest.raises(SystemExit):
            call_tool(tool)
        parsers = [seen.pop('parser')]
        for parser in parsers:
            assert 'example' in (parser.epilog or ''), tool
            for action in parser._actions:
                if isinstance(action, argparse._SubParsersAction):
                    parsers.extend(action.choices.values())
                elif not isinstance(action, argparse._HelpAction):
                    assert action.help, f'{tool}: {action.option_strings or action.dest} has no help'
    torch.set_num_threads(int(os.environ.get('OMP_NUM_THREADS', '2')))


def test_an_error_from_a_dataloader_worker_prints_only_its_message():
    from torch._utils import ExceptionWrapper
    from bevstack.cli import message_of
    from bevstack.datasets import SampleLoadError
    text = 'image file samples/CAM_FRONT/a.jpg of sample tok-3 is a truncated JPEG'
    try:
        raise SampleLoadError(text, 'tok-3', 'samples/CAM_FRONT/a.jpg')
    except SampleLoadError:
        wrapped = ExceptionWrapper(where='in DataLoader worker process 0')  # what a worker sends back
    with pytest.raises(SampleLoadError) as info:
        wrapped.reraise()
    assert 'Original Traceback' in str(info.value) and message_of(info.value) == text
