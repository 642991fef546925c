"""Bad submissions get clear errors naming the sample token or field; a good one round-trips."""
import copy
import json
import math
import os

import pytest

from eval_tiny_world import noisy_submission, write_tiny_world
from bevstack.evaluation.gt_cache import load_ground_truth
from bevstack.evaluation.submission import SubmissionError, SubmissionWarning, load_submission


@pytest.fixture(scope='module')
def world(tmp_path_factory):
    root = str(tmp_path_factory.mktemp('subworld'))
    gt_boxes, tokens = write_tiny_world(root, samples_per_scene=3, agents=10, seed=3)
    gt = load_ground_truth(root, 'v1.0-mini', 'mini_val')
    sub = noisy_submission(gt_boxes, tokens, seed=2, fp_per_sample=2)
    return gt, sub, root


def _load(tmp_path, sub, gt):
    path = str(tmp_path / 'sub.json')
    with open(path, 'w') as f:
        json.dump(sub, f)
    return load_submission(path, gt)


def _first_token(sub):
    return next(t for t, v in sub['results'].items() if v)


def test_good_submission_loads(world, tmp_path):
    gt, sub, _ = world
    pred, meta = _load(tmp_path, sub, gt)
    assert len(pred) == sum(len(v) for v in sub['results'].values()) and meta['use_camera']


def test_missing_sample_token(world, tmp_path):
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    tok = gt.sample_tokens[2]
    del bad['results'][tok]
    with pytest.raises(SubmissionError, match=tok):
        _load(tmp_path, bad, gt)


def test_unknown_and_other_split_tokens(world, tmp_path):
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    bad['results']['not_a_token'] = []
    with pytest.raises(SubmissionError, match="'not_a_token'.*is not a sample"):
        _load(tmp_path, bad, gt)


@pytest.mark.parametrize('field,value,pattern', [
    ('translation', [1.0, math.nan, 0.0], r'translation holds a non-finite'),
    ('size', [1.0, math.inf, 1.0], r'size holds a non-finite'),
    ('velocity', [math.inf, 0.0], r'velocity may be NaN, never inf'),
    ('size', [1.0, 0.0, 1.0], r'size must be > 0'),
    ('rotation', [1.0, 0.0], r'rotation must be 4 numbers'),
    ('velocity', [0.0], r'velocity must be 2 numbers'),
    ('translation', [1.0, 2.0, 'x'], r'translation must be 3 numbers'),
    ('detection_score', math.nan, r'detection_score must be a finite number'),
    ('detection_name', 'tram', r"detection_name 'tram' is not one of"),
    ('attribute_name', 'vehicle.flying', r"attribute_name 'vehicle.flying'"),
])
def test_bad_box_values(world, tmp_path, field, value, pattern):
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    tok = _first_token(bad)
    bad['results'][tok][0][field] = value
    with pytest.raises(SubmissionError, match=pattern) as err:
        _load(tmp_path, bad, gt)
    assert tok in str(err.value) and field in str(err.value)


def test_nan_velocity_is_allowed(world, tmp_path):
    gt, sub, _ = world
    ok = copy.deepcopy(sub)
    ok['results'][_first_token(ok)][0]['velocity'] = [math.nan, math.nan]
    pred, _ = _load(tmp_path, ok, gt)
    assert math.isnan(pred.velocity[0, 0])


def test_nan_mark_string_is_not_read_as_nan(world, tmp_path):
    """orjson reads a NaN literal as the string "N": a file holding that string itself is read
    exactly (the stdlib), so a string in a velocity stays refused."""
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    tok = _first_token(bad)
    bad['results'][tok][0]['velocity'] = ['N', math.nan]
    bad['results'][tok][1]['velocity'] = [math.nan, math.nan]
    with pytest.raises(SubmissionError, match=r"velocity must be 2 numbers, got \['N', nan\]"):
        _load(tmp_path, bad, gt)


@pytest.mark.parametrize('field,value,pattern', [
    ('translation', '123', r'translation must be 3 numbers'),
    ('size', {'a': 1, 'b': 2, 'c': 3}, r'size must be 3 numbers'),
    ('velocity', [[1.0], [2.0]], r'velocity must be 2 numbers'),
])
def test_non_list_vectors_of_the_right_length(world, tmp_path, field, value, pattern):
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    tok = _first_token(bad)
    bad['results'][tok][0][field] = value
    bad['results'][tok][1]['velocity'] = [math.nan, 0.0]  # the NaN-mark reading as well
    with pytest.raises(SubmissionError, match=pattern):
        _load(tmp_path, bad, gt)


@pytest.mark.parametrize('with_nan_literal', [False, True])
@pytest.mark.parametrize('field,value', [
    ('translation', [1.0, '1', 0.5]), ('size', ['2', 1.0, 1.0]), ('rotation', [1.0, 0.0, 0.0, '0']),
    ('velocity', ['1', 0.0]), ('translation', [1.0, None, 0.5]), ('size', [1.0, 1.0, None]),
    ('rotation', [None, 0.0, 0.0, 1.0]), ('velocity', [None, 0.0]), ('velocity', [0.0, 'nan']),
])
def test_strings_and_nulls_in_vectors_are_refused(world, tmp_path, field, value, with_nan_literal):
    """np.fromiter alone reads "1" as 1.0 and null as NaN (the devkit crashes on both): the
    error names the sample token, the box index and the key, on both readings of the file
    (orjson, and orjson with NaN literals marked)."""
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    toks = [t for t, v in bad['results'].items() if len(v) >= 2]
    tok = toks[-1]
    bad['results'][tok][1][field] = value
    if with_nan_literal:
        bad['results'][toks[0]][0]['velocity'] = [math.nan, 0.0]
    with pytest.raises(SubmissionError, match=rf"results\[{tok!r}\]\[1\]\.{field} must be "
                                               rf"{len(value)} numbers, got") as err:
        _load(tmp_path, bad, gt)
    assert repr(value) in str(err.value)


def test_integers_in_vectors_are_numbers(world, tmp_path):
    gt, sub, _ = world
    ok = copy.deepcopy(sub)
    tok = _first_token(ok)
    box = ok['results'][tok][0]
    box.update(translation=[int(round(x)) for x in box['translation']], size=[1, 2, 3],
               rotation=[1, 0, 0, 0], velocity=[0, -1])
    ok['results'][tok][1]['velocity'] = [math.nan, 0.0]
    pred, _ = _load(tmp_path, ok, gt)
    row = [t for t in ok['results']].index(tok)
    first = sum(len(ok['results'][t]) for t in list(ok['results'])[:row])
    assert pred.size[first].tolist() == [1.0, 2.0, 3.0] and pred.velocity[first].tolist() == [0.0, -1.0]
    assert pred.yaw[first] == 0.0 and math.isnan(pred.velocity[first + 1, 0])


def test_empty_file_is_not_json(world, tmp_path):
    gt, _, _ = world
    path = tmp_path / 'empty.json'
    path.write_text('')
    with pytest.raises(SubmissionError, match='not valid JSON'):
        load_submission(str(path), gt)


def test_missing_key_and_too_many_boxes(world, tmp_path):
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    tok = _first_token(bad)
    del bad['results'][tok][0]['attribute_name']
    with pytest.raises(SubmissionError, match=rf"{tok}.*has no 'attribute_name'"):
        _load(tmp_path, bad, gt)
    bad = copy.deepcopy(sub)
    bad['results'][tok] = bad['results'][tok][:1] * 501
    with pytest.raises(SubmissionError, match=rf"sample '{tok}' has 501 boxes.*at most 500"):
        _load(tmp_path, bad, gt)


def test_no_meta_is_refused(world, tmp_path):
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    del bad['meta']
    with pytest.raises(SubmissionError, match=r"no 'meta' field"):  # the devkit: KeyError
        _load(tmp_path, bad, gt)


@pytest.mark.parametrize('meta,pattern', [
    ({'use_camera': True}, r'meta.use_lidar is missing'),
    ({'use_camera': 'yes', 'use_lidar': False, 'use_radar': False, 'use_map': False,
      'use_external': False}, r'meta.use_camera must be true/false'),
])
def test_bad_meta_values_are_scored_with_a_warning(world, tmp_path, meta, pattern):
    """The devkit passes meta through unread: such a file is scored, with a warning."""
    gt, sub, _ = world
    bad = copy.deepcopy(sub)
    bad['meta'] = meta
    with pytest.warns(SubmissionWarning, match=pattern):
        pred, got = _load(tmp_path, bad, gt)
    assert got == meta and len(pred) == sum(len(v) for v in sub['results'].values())


def test_eval_nuscenes_cli(world, tmp_path):
    import subprocess
    import sys
    gt, sub, root = world
    path = str(tmp_path / 'sub.json')
    with open(path, 'w') as f:
        json.dump(sub, f)
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, os.path.join(repo, 'tools', 'eval_nuscenes.py'), path,
                          '--dataroot', root, '--version', 'v1.0-mini', '--eval-set', 'mini_val',
                          '--output-dir', str(tmp_path / 'o'), '--cache-dir', str(tmp_path / 'c'),
                          '--plot'],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert 'NDS:' in out.stdout
    summary = json.loads((tmp_path / 'o' / 'metrics_summary.json').read_text())
    assert 0 <= summary['nd_score'] <= 1 and 'car' in summary['label_aps']
    assert (tmp_path / 'o' / 'pr_curves.png').stat().st_size > 10_000
    bad = copy.deepcopy(sub)
    bad['results'].pop(gt.sample_tokens[0])
    with open(path, 'w') as f:
        json.dump(bad, f)
    out = subprocess.run([sys.executable, os.path.join(repo, 'tools', 'eval_nuscenes.py'), path,
                          '--dataroot', root, '--version', 'v1.0-mini', '--eval-set', 'mini_val',
                          '--output-dir', str(tmp_path / 'o2')], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode != 0 and gt.sample_tokens[0] in out.stderr
