"""Session fixtures of the tiny robot world (issue 24) and its BEV labels."""
import pytest

ROBOT_VERSION = 'v1.0-mini'
# one kind, 3 environments (train, val-only, test-only) x 2 trajectories x 2 key frames, small images
ROBOT_KWARGS = dict(version=ROBOT_VERSION, environments=('urban',), envs_per_kind=3, trajectories=2,
                    samples_per_scene=2, image_size=(96, 72), seed=0, lidar_points=500, progress=False, workers=1)


@pytest.fixture(scope='session')
def robot_root(tmp_path_factory):
    """Root of a tiny robot world (tables, 4 cameras, depth, semantic, class map), made once."""
    from bevstack.datasets.synthetic.robot import generate_robot_world
    return generate_robot_world(tmp_path_factory.mktemp('robot_world'), **ROBOT_KWARGS)


@pytest.fixture(scope='session')
def robot_labels(robot_root):
    """The BEV labels of the tiny robot world (min_points=1: the tiny images are sparse far out)."""
    from bevstack.datasets.bev_labels import LabelConfig, generate_bev_labels
    stats = generate_bev_labels(robot_root, ROBOT_VERSION, LabelConfig(min_points=1), progress=False)
    return robot_root / 'bev_labels', stats
