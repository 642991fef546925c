"""Session fixtures of the info cache and dataset pipeline (owned by the dataset area).

``synthetic_info_path``: the info cache of the ``synthetic_root`` world, built once per run.
``synthetic_dataset_cfg``: a ``NuScenesDataset`` config (mini_train, the synthetic_tiny test
pipeline) over that world; copy it and change ``split`` / ``pipeline`` as needed.
"""
import copy
import os

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope='session')
def synthetic_info_path(synthetic_root, tmp_path_factory):
    from bevstack.datasets.info_cache import create_info_cache
    out_dir = tmp_path_factory.mktemp('synthetic_infos')
    return create_info_cache(str(synthetic_root), 'v1.0-mini', out_dir=str(out_dir),
                             verbose=False)


@pytest.fixture(scope='session')
def _synthetic_dataset_cfg(synthetic_root, synthetic_info_path):
    from bevstack.config import Config
    cfg = Config.fromfile(os.path.join(REPO, 'configs', '_base_', 'datasets',
                                       'synthetic_tiny.py'))
    return dict(type='NuScenesDataset', data_root=str(synthetic_root), version='v1.0-mini',
                split='mini_train', info_path=synthetic_info_path,
                pipeline=cfg.to_dict()['test_pipeline'])


@pytest.fixture
def synthetic_dataset_cfg(_synthetic_dataset_cfg):
    return copy.deepcopy(_synthetic_dataset_cfg)
