"""File-to-metrics path (GT cache + submission + filters + core) against DetectionEval.main()."""
import json
import os

import numpy as np
import pytest

from eval_devkit_helpers import assert_summaries_equal
from eval_tiny_world import noisy_submission, write_tiny_world
from bevstack.evaluation.gt_cache import build_ground_truth, cache_path, load_ground_truth
from bevstack.evaluation.nuscenes_eval import run_eval


def _devkit_summary(root, version, split, result_path, out_dir):
    from nuscenes import NuScenes
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    nusc = NuScenes(version=version, dataroot=root, verbose=False)
    ev = DetectionEval(nusc, config_factory('detection_cvpr_2019'), result_path, split, out_dir,
                       verbose=False)
    return ev.main(render_curves=False), ev


@pytest.fixture(scope='module')
def tiny_world(tmp_path_factory):
    root = str(tmp_path_factory.mktemp('tinyworld'))
    gt_boxes, tokens = write_tiny_world(root, samples_per_scene=5, agents=40)
    path = os.path.join(root, 'results.json')
    noisy_submission(gt_boxes, tokens, seed=1, path=path)
    return root, path, gt_boxes, tokens


def test_tiny_world_equal_devkit(tiny_world, tmp_path):
    root, path, _, _ = tiny_world
    theirs, ev = _devkit_summary(root, 'v1.0-mini', 'mini_val', path, str(tmp_path / 'devkit'))
    ours = run_eval(path, root, 'v1.0-mini', 'mini_val', str(tmp_path / 'ours'), verbose=False)
    assert_summaries_equal(ours, theirs)
    with open(tmp_path / 'ours' / 'metrics_summary.json') as f:
        on_disk = json.load(f)
    assert set(on_disk) == set(theirs) and on_disk['meta'] == theirs['meta']
    # the GT after filters is the devkit's, box for box
    from bevstack.evaluation.detection import DetectionProtocol
    gt = load_ground_truth(root, 'v1.0-mini', 'mini_val')
    kept = gt.filtered(DetectionProtocol())
    assert len(kept) == len(ev.gt_boxes.all)
    theirs_xy = np.array([b.translation for b in ev.gt_boxes.all])
    np.testing.assert_allclose(np.sort(kept.translation[:, 0]), np.sort(theirs_xy[:, 0]))
    assert len(kept) < len(gt.boxes)  # the filters removed something (range / points / racks)
    from bevstack.evaluation.detection.filters import points_in_racks
    assert points_in_racks(gt.boxes.translation, gt.boxes.sample_idx, gt.racks).sum() >= 3


def test_gt_velocity_and_attrs_match_devkit(tiny_world):
    from nuscenes import NuScenes
    from nuscenes.eval.common.loaders import load_gt
    from nuscenes.eval.detection.data_classes import DetectionBox
    root = tiny_world[0]
    nusc = NuScenes(version='v1.0-mini', dataroot=root, verbose=False)
    theirs = load_gt(nusc, 'mini_val', DetectionBox)
    ours = build_ground_truth(root, 'v1.0-mini', 'mini_val')
    assert ours.sample_tokens == theirs.sample_tokens
    vel = np.array([b.velocity for b in theirs.all], dtype=float)
    np.testing.assert_allclose(ours.boxes.velocity, vel, rtol=1e-12, equal_nan=True)
    assert np.isnan(vel).any()
    from bevstack.constants import ATTRIBUTES
    names = [ATTRIBUTES[a] if a >= 0 else '' for a in ours.boxes.attrs]
    assert names == [b.attribute_name for b in theirs.all]


def test_gt_cache_invalidated_by_table_change(tiny_world, tmp_path):
    root = tiny_world[0]
    cache = str(tmp_path / 'cache')
    p1 = cache_path(root, 'v1.0-mini', 'mini_val', cache)
    load_ground_truth(root, 'v1.0-mini', 'mini_val', cache)
    assert os.path.isfile(p1)
    assert cache_path(root, 'v1.0-mini', 'mini_train', cache) != p1
    table = os.path.join(root, 'v1.0-mini', 'sample_annotation.json')
    with open(table) as f:
        anns = json.load(f)
    anns[0]['translation'][0] += 1.0
    with open(table, 'w') as f:
        json.dump(anns, f)
    st = os.stat(table)
    os.utime(table, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    p2 = cache_path(root, 'v1.0-mini', 'mini_val', cache)
    assert p2 != p1
    fresh = load_ground_truth(root, 'v1.0-mini', 'mini_val', cache)
    rebuilt = build_ground_truth(root, 'v1.0-mini', 'mini_val')
    np.testing.assert_array_equal(fresh.boxes.translation, rebuilt.boxes.translation)
    with pytest.raises(ValueError, match='trainval'):
        load_ground_truth(root, 'v1.0-mini', 'val', cache)


def test_split_lists_equal_devkit():
    from nuscenes.utils.splits import create_splits_scenes
    from bevstack.evaluation.gt_cache import predefined_splits
    assert predefined_splits() == create_splits_scenes()


def test_what_the_devkit_scores_is_scored_with_warnings(tiny_world, tmp_path):
    """A zero quaternion (yaw 0), an infinite translation (range-filtered) and a non-bool meta
    value: the devkit scores such a file; so does bevstack, equal to it, warning by sample."""
    from bevstack.evaluation.submission import SubmissionWarning
    root, path, _, _ = tiny_world
    with open(path) as f:
        sub = json.load(f)
    toks = [t for t, v in sub['results'].items() if len(v) >= 2]
    sub['results'][toks[0]][0]['rotation'] = [0, 0, 0, 0]
    sub['results'][toks[0]][1]['rotation'] = [0.0, 0.0, 0.0, 0.0]
    sub['results'][toks[1]][0]['translation'] = [float('inf'), 0.0, 0.0]
    sub['meta']['use_map'] = 0
    odd = str(tmp_path / 'odd.json')
    with open(odd, 'w') as f:
        json.dump(sub, f)
    theirs, _ = _devkit_summary(root, 'v1.0-mini', 'mini_val', odd, str(tmp_path / 'devkit'))
    with pytest.warns(SubmissionWarning) as record:
        ours = run_eval(odd, root, 'v1.0-mini', 'mini_val', str(tmp_path / 'ours'), verbose=False)
    text = ' '.join(str(w.message) for w in record)
    assert '2 boxes have the zero quaternion' in text and toks[0] in text
    assert 'infinite translation' in text and toks[1] in text and 'meta.use_map' in text
    assert_summaries_equal(ours, theirs, tol=1e-12)
