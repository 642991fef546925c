"""On the project's synthetic world: noisy predictions through DetectionEval vs ours (1e-6)."""
import json
import os

import pytest

from eval_devkit_helpers import assert_summaries_equal
from eval_tiny_world import noisy_submission
from bevstack.constants import CATEGORY_TO_DETECTION
from bevstack.evaluation.gt_cache import predefined_splits
from bevstack.evaluation.nuscenes_eval import run_eval


def _gt_and_tokens(root, version, split):
    tab = lambda name: json.load(open(os.path.join(root, version, f'{name}.json')))  # noqa: E731
    names = set(predefined_splits()[split])
    scenes = {s['token'] for s in tab('scene') if s['name'] in names}
    tokens = [s['token'] for s in tab('sample') if s['scene_token'] in scenes]
    cat = {c['token']: c['name'] for c in tab('category')}
    inst = {i['token']: cat[i['category_token']] for i in tab('instance')}
    keep = set(tokens)
    gt = [dict(a, detection_name=CATEGORY_TO_DETECTION[inst[a['instance_token']]])
          for a in tab('sample_annotation')
          if a['sample_token'] in keep and inst[a['instance_token']] in CATEGORY_TO_DETECTION]
    return gt, tokens


@pytest.mark.parametrize('split', ['mini_train', 'mini_val'])
def test_synthetic_world_equal_devkit(synthetic_root, synthetic_version, split, tmp_path):
    from nuscenes import NuScenes
    from nuscenes.eval.detection.config import config_factory
    from nuscenes.eval.detection.evaluate import DetectionEval
    root = str(synthetic_root)
    gt, tokens = _gt_and_tokens(root, synthetic_version, split)
    assert tokens and gt
    path = str(tmp_path / 'results.json')
    noisy_submission(gt, tokens, seed=11, fp_per_sample=10, path=path)
    nusc = NuScenes(version=synthetic_version, dataroot=root, verbose=False)
    theirs = DetectionEval(nusc, config_factory('detection_cvpr_2019'), path, split,
                           str(tmp_path / 'dk'), verbose=False).main(render_curves=False)
    ours = run_eval(path, root, synthetic_version, split, str(tmp_path / 'ours'),
                    cache_dir=str(tmp_path / 'cache'), verbose=False)
    assert_summaries_equal(ours, theirs)
    assert ours['mean_ap'] > 0.05
