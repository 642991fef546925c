"""tools/create_data.py synthetic: arguments reach the generator; bad input is refused clearly."""
import importlib.util
import json
from pathlib import Path

import pytest

_SPEC = importlib.util.spec_from_file_location('create_data', Path(__file__).parents[2] / 'tools' / 'create_data.py')
create_data = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(create_data)


def test_synthetic_subcommand_writes_tables(tmp_path):
    out = tmp_path / 'world'
    rc = create_data.main(['synthetic', '--out', str(out), '--scenes', '3', '--samples-per-scene', '2',
                           '--image-size', '64x36', '--seed', '5', '--no-render', '--agents-per-scene', '12'])
    assert rc == 0
    meta = json.loads((out / 'synthetic_world.json').read_text())
    assert meta['seed'] == 5 and meta['image_size'] == [64, 36] and len(meta['scenes']) == 3
    scenes = json.loads((out / 'v1.0-mini' / 'scene.json').read_text())
    assert [s['nbr_samples'] for s in scenes] == [2, 2, 2]
    sd = json.loads((out / 'v1.0-mini' / 'sample_data.json').read_text())
    assert {r['width'] for r in sd if r['fileformat'] == 'jpg'} == {64}
    assert not (out / 'samples').exists()  # --no-render writes no sensor files


@pytest.mark.parametrize('size', ['800', '800x', 'axb', '8x8'])
def test_bad_image_size_is_refused(size, capsys):
    with pytest.raises(SystemExit):
        create_data.main(['synthetic', '--out', 'x', '--image-size', size])
    assert '--image-size' in capsys.readouterr().err


def test_bad_version_names_the_suffix_rule(tmp_path):
    from bevstack.datasets.synthetic import generate_world
    with pytest.raises(ValueError, match='mini, trainval or test'):
        generate_world(tmp_path, version='v2.0-foo', scenes=2, render=False, progress=False)
    with pytest.raises(ValueError, match='samples_per_scene'):
        generate_world(tmp_path, scenes=2, samples_per_scene=1, render=False, progress=False)


def test_offroad_world_from_the_cli(tmp_path, capsys):
    out = tmp_path / 'offroad'
    rc = create_data.main(['synthetic', '--world', 'offroad', '--stereo', '--baseline', '0.15', '--out', str(out),
                           '--scenes', '2', '--samples-per-scene', '2', '--image-size', '48x32', '--workers', '1'])
    assert rc == 0
    meta = json.loads((out / 'synthetic_world.json').read_text())
    assert meta['world'] == 'offroad' and meta['stereo'] and meta['baseline'] == 0.15
    assert 'label balance background / road / semi-road' in capsys.readouterr().out
    assert len(list((out / 'samples' / 'CAM_STEREO_RIGHT').glob('*.jpg'))) == 4


def test_misplaced_world_options_are_named(capsys):
    with pytest.raises(SystemExit):
        create_data.main(['synthetic', '--out', 'x', '--environments', 'urban'])
    assert '--world robot only' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        create_data.main(['synthetic', '--out', 'x', '--stereo'])
    assert '--world offroad only' in capsys.readouterr().err
