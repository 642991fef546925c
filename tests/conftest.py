"""Shared pytest fixtures. Each area keeps its session fixtures in its own plugin file."""
import os

import pytest

os.environ.setdefault('OMP_NUM_THREADS', '2')

# tests/ is on sys.path (pytest's default 'prepend' import mode): keep test file names unique.
pytest_plugins = ['fixtures_world', 'fixtures_data', 'fixtures_robot', 'fixtures_indoor']


@pytest.fixture(autouse=True)
def _limit_torch_threads():
    """Keep torch to the CI machine's 2 cores and make tests repeatable."""
    try:
        import torch
    except ImportError:  # foundation tests do not need torch
        yield
        return
    torch.set_num_threads(int(os.environ.get('OMP_NUM_THREADS', '2')))
    yield
