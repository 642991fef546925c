"""Session fixture of the tiny indoor world (issue 26): 2 rooms (one mini_train, one mini_val scene) x 2 scans."""
import pytest

INDOOR_KWARGS = dict(version='v1.0-mini', scenes=2, samples_per_scene=2, seed=3, n_points=6000, progress=False)


@pytest.fixture(scope='session')
def indoor_world(tmp_path_factory):
    """Root of a tiny indoor world (tables, LIDAR_TOP scans, per-point instance ids, footprints), made once."""
    from bevstack.datasets.synthetic.indoor import generate_indoor_world
    return generate_indoor_world(tmp_path_factory.mktemp('indoor_world'), **INDOOR_KWARGS)
