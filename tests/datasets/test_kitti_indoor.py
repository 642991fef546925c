"""tools/create_data.py kitti_indoor (issue 26): a tiny KITTI-format folder written here -> the tables
IndoorBEVDataset reads. Boxes come back in the LiDAR frame (by hand without calib, round trip through a
calib file), footprints are the rotated boxes, and bad input names the file and line."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from bevstack.datasets import DataError, IndoorBEVDataset
from bevstack.datasets.kitti_indoor import convert_kitti_indoor, parse_label_file
from bevstack.datasets.transforms import Compose
from bevstack.geometry import wrap_angle

ROOT = Path(__file__).parents[2]
PR = (-3.2, -3.2, -0.35, 3.2, 3.2, 2.0)


def _line(name, hwl, loc, ry):
    return f'{name} 0.00 0 0.0 0 0 10 10 {hwl[0]} {hwl[1]} {hwl[2]} {loc[0]} {loc[1]} {loc[2]} {ry}\n'


def _lidar_to_label(boxes, names, lidar2rect):
    """The KITTI label lines of LiDAR-frame boxes (x, y, z, w, l, h, yaw) under a 4x4 LiDAR -> rect camera."""
    lines = []
    for name, b in zip(names, boxes):
        bottom = lidar2rect @ np.r_[b[0], b[1], b[2] - b[5] / 2, 1.0]
        head = lidar2rect[:3, :3] @ np.r_[np.cos(b[6]), np.sin(b[6]), 0.0]
        lines.append(_line(name, (b[5], b[3], b[4]), bottom[:3], np.arctan2(-head[2], head[0])))
    return lines


def _scan(path, boxes, n=200, seed=0):
    rng = np.random.default_rng(seed)
    pts = []
    for b in boxes:  # points inside each box, so footprints and points can be checked together
        local = rng.uniform(-0.45, 0.45, (n, 3)) * np.r_[b[4], b[3], b[5]]
        c, s = np.cos(b[6]), np.sin(b[6])
        pts.append(np.c_[b[0] + c * local[:, 0] - s * local[:, 1], b[1] + s * local[:, 0] + c * local[:, 1],
                         b[2] + local[:, 2], np.ones(n)])
    np.concatenate(pts or [np.zeros((0, 4))]).astype(np.float32).tofile(path)


BOXES = [np.array([[1.5, -1.0, 0.4, 0.5, 0.8, 1.0, 0.3], [-1.0, 1.2, 0.5, 0.6, 1.2, 0.9, -2.0]]),
         np.array([[0.8, 0.9, 0.6, 0.4, 0.4, 1.5, 1.2]]),
         np.array([[-1.5, -1.5, 0.3, 0.7, 0.7, 0.7, 3.0]])]
NAMES = [['table', 'chair'], ['person'], ['chair']]


def _calib_matrix():
    """A LiDAR -> rectified camera with a turn about the vertical and an offset (rows of a KITTI calib)."""
    axes = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)  # lidar -> camera axes
    a = 0.2
    rect = np.eye(4)
    rect[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]  # about the camera's y
    velo2cam = axes.copy()
    velo2cam[:3, 3] = [0.05, -0.1, 0.3]
    return rect, velo2cam


def _write_folder(root, calib=False, training=False):
    base = root / 'training' if training else root
    for d in ('velodyne', 'label_2') + (('calib',) if calib else ()):
        (base / d).mkdir(parents=True, exist_ok=True)
    rect, velo2cam = _calib_matrix()
    lidar2rect = rect @ velo2cam if calib else np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.]])
    for i, (boxes, names) in enumerate(zip(BOXES, NAMES)):
        fid = f'{i:06d}'
        _scan(base / 'velodyne' / f'{fid}.bin', boxes, seed=i)
        lines = _lidar_to_label(boxes, names, lidar2rect) + ['DontCare -1 -1 -10 0 0 5 5 -1 -1 -1 -1000 -1000 -1000 -10\n']
        (base / 'label_2' / f'{fid}.txt').write_text(''.join(lines))
        if calib:
            (base / 'calib' / f'{fid}.txt').write_text(
                'P0: ' + ' '.join(['0'] * 12) + '\nR0_rect: ' + ' '.join(map(str, rect[:3, :3].ravel())) +
                '\nTr_velo_to_cam: ' + ' '.join(map(str, velo2cam[:3].ravel())) + '\n')
    return root


def _check_boxes(out):
    train = IndoorBEVDataset(out, version='v1.0-kitti', split='kitti_train', classes=('chair', 'person', 'table'))
    val = IndoorBEVDataset(out, version='v1.0-kitti', split='kitti_val', classes=('chair', 'person', 'table'))
    assert len(train) == 2 and len(val) == 1  # the last ceil(0.2 * 3) scans are kitti_val
    for rec, boxes, names in zip(train.infos + val.infos, BOXES, NAMES):
        np.testing.assert_allclose(rec['gt_boxes'][:, :6], boxes[:, [0, 1, 2, 3, 4, 5]], atol=1e-9)
        np.testing.assert_allclose(wrap_angle(rec['gt_boxes'][:, 6] - boxes[:, 6]), 0, atol=1e-9)
        assert [train.CLASSES[i] for i in rec['gt_labels']] == names
    return train


def test_default_axes_by_hand(tmp_path):
    names, vals = parse_label_file(str(_write_folder(tmp_path / 'k') / 'label_2' / '000001.txt'))
    assert names == ['person'] and vals.shape == (1, 14)  # DontCare left out
    from bevstack.geometry import kitti_boxes_to_lidar
    box = kitti_boxes_to_lidar([[1.0, 0.45, 3.0]], [[1.0, 0.5, 0.8]], [0.0])[0]
    np.testing.assert_allclose(box[:7], [3.0, -1.0, 0.05, 0.5, 0.8, 1.0, -np.pi / 2], atol=1e-12)
    box = kitti_boxes_to_lidar([[0, 0, 0]], [[1, 1, 1]], [np.pi / 2])[0]
    assert abs(wrap_angle(box[6] - np.pi)) < 1e-12  # -ry - pi/2


@pytest.mark.parametrize('calib,training', [(False, False), (True, True)])
def test_tables_boxes_and_footprints_in_the_lidar_frame(tmp_path, calib, training):
    root = _write_folder(tmp_path / 'k', calib=calib, training=training)
    out = convert_kitti_indoor(str(root), out=str(tmp_path / 'cache'), progress=False)
    train = _check_boxes(out)
    load = [dict(type='LoadLidarPoints', load_dim=4), dict(type='LoadFootprints')]
    raster = lambda mode: [dict(type='RasterizeFootprints', point_cloud_range=PR, voxel_size=(0.05, 0.05),  # noqa
                                footprint=mode)]
    poly = Compose(load + raster('polygon'))(train.get_results(0))
    box = Compose(load + raster('box'))(train.get_results(0))
    np.testing.assert_array_equal(poly['gt_masks'], box['gt_masks'])
    assert len(poly['gt_masks']) == 2 and len(poly['points']) == 400
    from bevstack.geometry import points_in_boxes
    assert points_in_boxes(poly['points'][:, :3].astype(np.float64), poly['gt_boxes']).any(1).all()


def test_each_box_counts_its_points_and_a_box_no_point_hit_is_left_out(tmp_path):
    root = _write_folder(tmp_path / 'k')
    lidar2rect = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1.]])  # the default axes
    label = root / 'label_2' / '000000.txt'  # a third box, in scan 0, where no point lies
    label.write_text(label.read_text() + _lidar_to_label(np.array([[2.5, 2.5, 0.4, 0.5, 0.5, 0.8, 0.0]]), ['chair'],
                                                         lidar2rect)[0])
    out = convert_kitti_indoor(str(root), out=str(tmp_path / 'cache'), progress=False)
    anns = json.loads((Path(out) / 'v1.0-kitti' / 'sample_annotation.json').read_text())
    assert sorted(a['num_lidar_pts'] for a in anns) == [0, 200, 200, 200, 200]  # _scan: 200 points in each box
    kept = IndoorBEVDataset(out, version='v1.0-kitti', split='kitti_train', classes=('chair', 'person', 'table'))
    every = IndoorBEVDataset(out, version='v1.0-kitti', split='kitti_train', classes=('chair', 'person', 'table'),
                             min_lidar_points=0)
    assert len(kept.infos[0]['gt_boxes']) == 2 and len(every.infos[0]['gt_boxes']) == 3


def test_the_kitti_config_builds_its_data(tmp_path):
    from bevstack.cli import load_config
    from bevstack.engine import build_dataset
    from bevstack.engine.build import register_builtins
    register_builtins()
    out = convert_kitti_indoor(str(_write_folder(tmp_path / 'k')), progress=False)
    cfg = load_config(str(ROOT / 'configs/indoorbev/indoorbev_tiny_kitti.py'),
                      [f'data_root={out}', "class_names=('chair','person','table')", 'num_classes=3', 'movable=(0,1,2)'])
    for split in ('train', 'val'):
        sample = build_dataset(cfg.data, split)[0]
        assert sample['gt_masks'].shape[1:] == (128, 128) and len(sample['gt_masks']) == len(sample['gt_labels']) >= 1


def _expect(tmp_path, match, edit):
    root = _write_folder(tmp_path / 'bad')
    edit(root)
    with pytest.raises(DataError, match=match):
        convert_kitti_indoor(str(root), progress=False)


def test_bad_input_names_the_file_and_line(tmp_path):
    def short_line(root):
        p = root / 'label_2' / '000001.txt'
        p.write_text(p.read_text() + 'chair 0 0 0 0 0 1 1 1 1 1 1 1 1\n')
    _expect(tmp_path / 'a', r'label_2/000001\.txt:3: a KITTI label line has 15 fields.*got 14', short_line)

    def word(root):
        (root / 'label_2' / '000002.txt').write_text(_line('chair', (1, 1, 'abc'), (0, 0, 3), 0))
    _expect(tmp_path / 'b', r"label_2/000002\.txt:1: field 11 \('abc'\) is not a number", word)

    def flat(root):
        (root / 'label_2' / '000000.txt').write_text(_line('chair', (1, 0, 1), (0, 0, 3), 0))
    _expect(tmp_path / 'c', r'000000\.txt:1: dimensions h w l must be finite and > 0', flat)
    _expect(tmp_path / 'd', r'000001\.bin: 13 bytes is no multiple of the KITTI point stride',
            lambda root: (root / 'velodyne' / '000001.bin').write_bytes(b'x' * 13))
    _expect(tmp_path / 'e', r'000002\.bin has no label file .*000002\.txt',
            lambda root: (root / 'label_2' / '000002.txt').unlink())

    def calib(root):
        (root / 'calib').mkdir()
        for i in range(3):
            (root / 'calib' / f'{i:06d}.txt').write_text('R0_rect: 1 0 0 0 1 0 0 0 1\n')
    _expect(tmp_path / 'f', r'calib/000000\.txt: needs Tr_velo_to_cam with 12 numbers', calib)
    with pytest.raises(DataError, match='expected velodyne/ and label_2/'):
        convert_kitti_indoor(str(tmp_path), progress=False)


def test_create_data_cli(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / 'tools'))
    import create_data
    root = _write_folder(tmp_path / 'k')
    assert create_data.main(['kitti_indoor', '--root', str(root), '--val-fraction', '0.4']) == 0
    assert "categories ['chair', 'person', 'table']" in capsys.readouterr().out
    ds = IndoorBEVDataset(str(root), version='v1.0-kitti', split='kitti_val', classes=('chair',))
    assert len(ds) == 2
