"""BEV label generation (issue 24 sections 2, 7, 8): the gap rule, the mode filter, rendered
overhangs (table = obstacle, bridge = floor + ceiling), the npz files and the bad-input errors."""
import json
import shutil

import cv2
import numpy as np
import pytest

from bevstack.config.errors import ConfigError
from bevstack.datasets.bev_labels import (ClassMap, LabelConfig, VoxelAccumulator, backproject, frame_labels,
                                          generate_bev_labels, ground_layers, mode_filter)
from bevstack.datasets.bev_labels.columns import unobserved_ground
from bevstack.datasets.bev_labels.generate import write_preview
from bevstack.datasets.errors import DataError
from bevstack.datasets.synthetic.core.heightfield import HeightField
from bevstack.datasets.synthetic.core.images import aux_name, depth_to_mm
from bevstack.datasets.synthetic.core.render import render_view
from bevstack.datasets.synthetic.core.rig import robot_rig
from bevstack.datasets.synthetic.core.scene import Scene
from bevstack.datasets.synthetic.robot.classes import ID, PALETTE, class_map_record
from bevstack.datasets.synthetic.robot.environment import BRIDGE_UNDERSIDE, TABLE_TOP, add_bridge, add_table
from bevstack.geometry import make_transform, yaw_to_quat

VERSION = 'v1.0-mini'


def _columns(columns, gap=1.5, min_points=3):
    """Cells from a list of z lists (labels = point index within the column), shuffled."""
    cell = np.concatenate([np.full(len(c), i) for i, c in enumerate(columns)])
    z = np.concatenate([np.asarray(c, float) for c in columns])
    lab = np.concatenate([np.arange(len(c)) for c in columns]).astype(np.uint8)
    perm = np.random.default_rng(0).permutation(len(z))
    return ground_layers(cell[perm], z[perm], lab[perm], len(columns), gap, min_points)


def test_gap_rule_on_hand_made_columns():
    out = _columns([[0, 0.1, 0.2, 2.0], [0.0, 0.25, 0.5, 2.0], [0.3, 0.1, 0.2], [0.0, 5.0], [], [0, 0.1, 1.7, 1.8, 5.0]])
    assert (out['min_ground'][0], out['max_ground'][0], out['ceiling'][0]) == (0.0, pytest.approx(0.2), 2.0)
    assert out['semantic'][0] == 2  # the class of the max-ground point
    assert out['max_ground'][1] == 2.0 and np.isnan(out['ceiling'][1])  # a gap of exactly 1.5 m is no gap
    assert out['max_ground'][2] == pytest.approx(0.3) and np.isnan(out['ceiling'][2])  # no gap: the top point
    assert np.isnan(out['max_ground'][3]) and out['semantic'][3] == 255 and out['count'][3] == 2  # < min_points
    assert np.isnan(out['min_ground'][4]) and out['count'][4] == 0
    assert out['max_ground'][5] == pytest.approx(0.1) and out['ceiling'][5] == pytest.approx(1.7)  # the first gap
    assert _columns([[0.0, 5.0]], min_points=1)['ceiling'][0] == 5.0


def test_cells_where_only_an_overhang_was_seen_are_found():
    # a floor at -0.6 m; one cell holds only a deck's underside (1.9 m), one a 0.75 m table top, one floor + deck
    floor = np.full((7, 7), -0.6, np.float32)
    floor[0, :] = np.nan
    floor[3, 3], floor[1, 1] = 1.9, 0.15
    layers = _columns([[-0.6, -0.6, -0.6, 1.9]])
    assert layers['min_ground'][0] == pytest.approx(-0.6)  # floor + deck: the floor is the cell's lowest point
    floor[5, 5] = layers['min_ground'][0]
    found = unobserved_ground(floor, gap=1.5)
    assert found.sum() == 1 and found[3, 3]  # not the table (0.75 m above the floor), not the NaN row
    assert not unobserved_ground(floor, gap=2.5).any()  # 2.5 m above the floor is not more than a 2.5 m gap


def test_the_preview_shows_cells_where_only_an_overhang_was_seen_in_white(tmp_path):
    elev = np.full((7, 7), -0.6, np.float32)
    elev[3, 2] = 1.9
    layers = {'semantic': np.zeros((7, 7), np.uint8), 'elev_max_ground': elev}
    write_preview(tmp_path / 'p.png', layers, 3.0, unobserved_ground(elev, 1.5))
    emap = cv2.imread(str(tmp_path / 'p.png'))[:, 7:]
    white = (emap == 255).all(-1)
    assert white.sum() == 1 and white[6 - 3, 6 - 2]  # forward up, left on the left: both axes flipped


def test_mode_filter_removes_a_lone_outlier_and_keeps_ignore():
    sem = np.zeros((7, 7), np.uint8)
    sem[3, 3] = 4
    sem[0, :] = 255
    sem[6, 6] = 1
    out = mode_filter(sem, 3, 5)
    assert out[3, 3] == 0 and (out[0] == 255).all() and out[6, 6] == 0
    half = np.zeros((6, 6), np.uint8)
    half[:, 3:] = 2
    assert (mode_filter(half, 3, 5) == half).all()  # a straight boundary stays (ties keep the own class)
    with pytest.raises(ValueError, match='smooth=2'):
        mode_filter(sem, 2, 5)


def test_voxel_downsampling_keeps_the_majority_label_and_the_mean():
    acc = VoxelAccumulator(0.05, 3)
    acc.add(np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.03]]), np.array([1, 2]))
    acc.add(np.array([[0.03, 0.04, 0.02], [1.0, 1.0, 1.0]]), np.array([2, 0]))
    pts, lab = acc.result()
    order = np.argsort(pts[:, 0])
    assert np.allclose(pts[order[0]], [0.02, 7 / 300, 0.02]) and list(lab[order]) == [2, 0]


def _render_overhang_scene():
    """A flat 30 m floor with a table at (3, 2) and a bridge at x = 5, seen by the robot rig from two poses."""
    n = 301
    scene = Scene(terrain=HeightField(-15.0, -15.0, 0.1, np.zeros((n, n)), np.full((n, n), ID['asphalt'], np.uint8)))
    add_table(scene, 3.0, 2.0, np.random.default_rng(0))
    add_bridge(scene, 5.0)
    size, rig = (160, 120), robot_rig((160, 120))
    acc = VoxelAccumulator(0.05, 6)
    lut = ClassMap(class_map_record()).lut
    poses, floor_z = [], []
    for x in (0.0, 1.0):
        ego2global = make_transform([x, 0.0, 0.0], yaw_to_quat(0.0))
        poses.append(ego2global)
        for cal in rig.values():
            cam2global = ego2global @ cal['cam2ego']
            view = render_view(scene, cam2global, cal['intrinsic'], size, PALETTE, np.array([0, 0, 1.0]))
            depth = depth_to_mm(view['depth']).astype(np.float32) / 1000.0  # the PNG's mm precision
            pts, valid = backproject(depth, cal['intrinsic'], cam2global)
            sem = view['semantic'][valid]
            floor_z.append(pts[sem == ID['asphalt'], 2])
            acc.add(pts, lut[sem])
    return acc.result(), poses, np.concatenate(floor_z)


def test_rendered_floor_table_and_bridge_columns():
    (points, labels), poses, floor_z = _render_overhang_scene()
    assert len(floor_z) > 1000 and np.abs(floor_z).max() < 1e-3  # flat floor: z = -h in the camera frame
    cfg = LabelConfig(min_points=1, smooth=1)
    layers = frame_labels(points, labels, poses[0], 0.6, cfg, 5)
    assert np.nanmin(layers['elev_min_ground']) == pytest.approx(-0.6, abs=1e-3)
    xs = -10 + (np.arange(200) + 0.5) * 0.1
    gx, gy = np.meshgrid(xs, xs, indexing='ij')
    table = (np.abs(gx - 3.0) < 0.5) & (np.abs(gy - 2.0) < 0.3) & (layers['elev_max_ground'] > -0.4)
    assert table.sum() >= 5
    assert np.abs(layers['elev_max_ground'][table] - (TABLE_TOP - 0.6)).max() < 0.06  # the table top, no gap
    assert np.isnan(layers['ceiling'][table]).all() and (layers['semantic'][table] == 3).all()
    under = (np.abs(gx - 5.0) < 1.3) & (np.abs(gy) < 2.5) & np.isfinite(layers['ceiling'])
    assert under.sum() >= 10
    assert np.abs(layers['elev_max_ground'][under] + 0.6).max() < 2e-3  # the floor under the bridge
    assert np.abs(layers['ceiling'][under] - (BRIDGE_UNDERSIDE - 0.6)).max() < 0.03
    assert (layers['semantic'][under] == 0).all()


def test_world_labels_files_and_counts(robot_labels):
    out, stats = robot_labels
    files = sorted(out.glob('*.npz'))
    assert len(files) == stats['frames'] == 12 and len(list((out / 'preview').glob('*.png'))) == 12
    lab = np.load(files[0])
    assert lab['semantic'].dtype == np.uint8 and lab['semantic'].shape == (200, 200)
    for key in ('elev_max_ground', 'elev_min_ground', 'ceiling'):
        assert lab[key].dtype == np.float32
    valid = np.isfinite(lab['elev_max_ground'])
    assert valid.sum() > 500 and (lab['semantic'][valid] < 5).mean() > 0.95 and (lab['semantic'][~valid] == 255).all()
    assert (lab['elev_min_ground'][valid] <= lab['elev_max_ground'][valid]).all()
    assert np.abs(lab['elev_max_ground'][valid]).max() <= 3.0
    assert stats['invalid_depth'] > 0 and stats['unmapped'] == 0  # the sky has no depth: counted
    recount = sum(int(unobserved_ground(np.load(f)['elev_min_ground'], 1.5).sum()) for f in files)
    assert stats['unobserved_ground_cells'] == recount < 0.2 * stats['valid_cells']
    assert json.loads((out / 'params.json').read_text())['config']['gap'] == 1.5


def _one_scene_copy(robot_root, tmp_path):
    root = tmp_path / 'w'
    shutil.copytree(robot_root, root, ignore=shutil.ignore_patterns('bev_labels'))
    from nuscenes import NuScenes
    nusc = NuScenes(VERSION, str(root), verbose=False)
    scene = nusc.scene[0]
    sample = nusc.get('sample', scene['first_sample_token'])
    sd = nusc.get('sample_data', sample['data']['CAM_LEFT'])
    return root, scene['name'], sample['token'], sd['filename']


def test_bad_images_and_unmapped_ids_are_named(robot_root, tmp_path):
    root, name, token, fname = _one_scene_copy(robot_root, tmp_path)
    run = dict(scenes=[name], progress=False, previews=False)
    sem_path, depth_path = root / aux_name(fname, 'semantic'), root / aux_name(fname, 'depth')
    sem = cv2.imread(str(sem_path), 0)
    bad = sem.copy()
    bad[0, :3] = 99
    cv2.imwrite(str(sem_path), bad)
    with pytest.raises(DataError, match=rf'{token}.*raw ids \[99\]'):
        generate_bev_labels(root, VERSION, **run)
    stats = generate_bev_labels(root, VERSION, LabelConfig(unmapped='ignore'), **run)
    assert stats['unmapped'] >= 1
    cv2.imwrite(str(sem_path), sem[:-2])
    with pytest.raises(DataError, match=rf'{token}.*{sem_path.name}.*is 96x70 but its RGB is 96x72'):
        generate_bev_labels(root, VERSION, **run)
    cv2.imwrite(str(sem_path), sem)
    depth_path.unlink()
    with pytest.raises(DataError, match=rf'{token}: depth image .*{depth_path.name} is missing'):
        generate_bev_labels(root, VERSION, **run)
    with pytest.raises(DataError, match=r"scenes \['nope'\]"):
        generate_bev_labels(root, VERSION, scenes=['nope'], progress=False)


def test_bad_label_parameters_name_the_key():
    with pytest.raises(ConfigError, match='range=20.05 is not divisible by res=0.1'):
        LabelConfig(range=20.05)
    with pytest.raises(ConfigError, match='gap=0'):
        LabelConfig(gap=0)
    with pytest.raises(ConfigError, match='smooth=4'):
        LabelConfig(smooth=4)
    with pytest.raises(ConfigError, match="unmapped='drop'"):
        LabelConfig(unmapped='drop')
    assert LabelConfig().size == 200 and LabelConfig(range=50, res=0.25).size == 200


def test_cli_writes_labels_with_the_seed_defaults(robot_root, tmp_path, capsys):
    import importlib.util
    from pathlib import Path
    spec = importlib.util.spec_from_file_location('create_bev_labels', Path(__file__).parents[2] / 'tools/create_bev_labels.py')
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    root, name, _, _ = _one_scene_copy(robot_root, tmp_path)
    assert tool.main(['--dataroot', str(root), '--version', VERSION, '--scenes', name, '--no-preview',
                      '--range', '10', '--res', '0.2']) == 0
    assert 'bev labels: 2 key frames' in capsys.readouterr().out
    lab = np.load(next((root / 'bev_labels').glob('*.npz')))
    assert lab['semantic'].shape == (50, 50)
    with pytest.raises(SystemExit):
        tool.main(['--dataroot', str(root), '--version', VERSION, '--unmapped', 'drop'])
