"""Session fixtures of the synthetic nuScenes-format world (owned by the world/data-generator area)."""
import pytest

SYNTHETIC_VERSION = 'v1.0-mini'
# 3 mini_train + 1 mini_val scene names, 4 key frames each, small images, depth and LiDAR on.
SYNTHETIC_KWARGS = dict(version=SYNTHETIC_VERSION, scenes=4, samples_per_scene=4, image_size=(200, 112),
                        seed=0, with_depth=True, render=True, agents_per_scene=24, progress=False,
                        workers=1)  # no fork inside the test process (torch may hold threads)


@pytest.fixture(scope='session')
def synthetic_version():
    """The nuScenes version name of the tiny synthetic world."""
    return SYNTHETIC_VERSION


@pytest.fixture(scope='session')
def synthetic_root(tmp_path_factory):
    """Root of a tiny synthetic world (tables, map expansion, images, LiDAR, depth), made once."""
    from bevstack.datasets.synthetic import generate_world
    return generate_world(tmp_path_factory.mktemp('synthetic_world'), **SYNTHETIC_KWARGS)
