"""IndoorBEVDataset and the LiDAR transforms (issue 26): records match the devkit, the bad-input rules of
section 6, the vectorised rasteriser equals shapely's cell-centre test, and every augmentation keeps points,
boxes and footprints consistent."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import ndimage
from shapely import contains_xy
from shapely.geometry import MultiPoint, Polygon
from shapely.ops import unary_union

from bevstack.datasets import DataError, IndoorBEVDataset, SampleLoadError, lidar_collate
from bevstack.datasets.synthetic.indoor import INDOOR_CLASSES, POINT_INSTANCE_DIR
from bevstack.datasets.transforms import (Compose, GlobalRotScaleFlipBEV, LoadFootprints, LoadLidarPoints,
                                          ObjectPerturb, RasterizeFootprints)
from bevstack.datasets.transforms.footprint_raster import rasterize_rings
from bevstack.datasets.transforms.lidar_aug import bev_overlap
from bevstack.geometry import points_in_boxes

PR = (-3.2, -3.2, -0.35, 3.2, 3.2, 2.0)
VOXEL = (0.05, 0.05)


def _with_instance_ids(results):
    """Append each point's instance id (the world's per-point file) as a last column."""
    stem = Path(results['lidar_path']).stem
    inst = np.fromfile(Path(results['data_root']) / POINT_INSTANCE_DIR / f'{stem}.bin', np.uint16)
    results['points'] = np.c_[results['points'], inst.astype(np.float32)]
    return results


def test_records_match_the_devkit_boxes_in_the_lidar_frame(indoor_world):
    from nuscenes import NuScenes
    ds = IndoorBEVDataset(indoor_world, split='mini_train')
    nusc = NuScenes('v1.0-mini', str(indoor_world), verbose=False)
    assert len(ds) == 2 and ds.CLASSES == INDOOR_CLASSES
    for rec in ds.infos:
        _, boxes, _ = nusc.get_sample_data(nusc.get('sample', rec['token'])['data']['LIDAR_TOP'])
        ref = {b.token: b for b in boxes}
        anns = nusc.get('sample', rec['token'])['anns']
        for box, label, tok in zip(rec['gt_boxes'], rec['gt_labels'], rec['instance_tokens']):
            ann = next(a for a in anns if nusc.get('sample_annotation', a)['instance_token'] == tok)
            b = ref[ann]
            np.testing.assert_allclose(box[:3], b.center, atol=1e-6)
            np.testing.assert_allclose(box[3:6], b.wlh, atol=1e-6)
            assert abs((box[6] - b.orientation.yaw_pitch_roll[0] + np.pi) % (2 * np.pi) - np.pi) < 1e-6
            assert INDOOR_CLASSES[label] == nusc.get('sample_annotation', ann)['category_name']


def test_unknown_class_names_list_the_valid_ones(indoor_world):
    with pytest.raises(DataError, match=r"\['sofa'\].*valid: \['cabinet', 'chair'"):
        IndoorBEVDataset(indoor_world, classes=('chair', 'sofa'))
    only = IndoorBEVDataset(indoor_world, classes=('chair', 'table'))
    assert all(set(r['gt_labels'].tolist()) <= {0, 1} for r in only.infos)


def test_bad_bin_size_names_the_file_size_and_stride(tmp_path):
    path = tmp_path / 'scan.bin'
    np.arange(13, dtype=np.float32).tofile(path)
    with pytest.raises(SampleLoadError, match=r'scan\.bin: 52 bytes is no multiple of the point stride 5.*4 or 5'):
        LoadLidarPoints(load_dim=5)(dict(lidar_path=str(path), token='t'))
    with pytest.raises(ValueError, match='load_dim=3'):
        LoadLidarPoints(load_dim=3)


def test_nonfinite_and_out_of_range_points_are_dropped_and_counted(tmp_path):
    pts = np.array([[0, 0, 0, 1], [np.nan, 0, 0, 1], [0, np.inf, 0, 1], [5, 0, 0, 1], [3.2, 0, 0, 1],
                    [1, 1, 1, 0]], np.float32)
    path = tmp_path / 'scan.bin'
    pts.tofile(path)
    out = LoadLidarPoints(load_dim=4, point_cloud_range=PR)(dict(lidar_path=str(path)))
    assert out['points_dropped'] == dict(nonfinite=2, out_of_range=2)  # x = x_max is out, as in the encoder
    np.testing.assert_array_equal(out['points'], pts[[0, 5]])
    path.write_bytes(b'')
    empty = LoadLidarPoints(load_dim=4)(dict(lidar_path=str(path)))
    assert empty['points'].shape == (0, 4)


def _cell_centres():
    xs = PR[0] + (np.arange(128) + 0.5) * VOXEL[0]
    ys = PR[1] + (np.arange(128) + 0.5) * VOXEL[1]
    return np.meshgrid(xs, ys, indexing='ij')


def test_rasteriser_equals_shapely_cell_centre_test_on_random_polygons():
    rng = np.random.default_rng(0)
    gx, gy = _cell_centres()
    rings, owner, shapes = [], [], []
    for g in range(12):
        parts = []
        for _ in range(1 + g % 3):  # up to 3 overlapping rings per instance: their union
            n = int(rng.integers(3, 12))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            rad = rng.uniform(0.2, 1.5, n)
            c = rng.uniform(-3.5, 3.5, 2)  # some cross the edge of the range
            ring = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang)], 1)
            ring = ring[::-1] if rng.random() < 0.5 else ring  # either orientation
            parts.append(ring)
            rings.append(ring)
            owner.append(g)
        shapes.append(unary_union([Polygon(r) for r in parts]))
    masks = rasterize_rings(rings, owner, 12, PR, VOXEL)
    for mask, shape in zip(masks, shapes):
        np.testing.assert_array_equal(mask, contains_xy(shape, gx, gy))
    assert masks.any(axis=(1, 2)).all()


def test_supersampled_raster_keeps_a_leaf_thinner_than_a_cell_in_one_piece():
    # a 4 cm x 0.9 m leaf at 30 deg, under 5 cm cells: the centre rule breaks it, 2 x 2 sub-centres do not
    c, s = np.cos(0.5236), np.sin(0.5236)
    leaf = np.array([(0.3 + c * x - s * y, 0.2 + s * x + c * y) for x, y in
                     ((0.45, 0.02), (-0.45, 0.02), (-0.45, -0.02), (0.45, -0.02))])
    coarse = rasterize_rings([leaf], [0], 1, PR, VOXEL)[0]
    fine = rasterize_rings([leaf], [0], 1, PR, VOXEL, supersample=2)[0]
    assert ndimage.label(coarse)[1] > 1 and ndimage.label(fine)[1] == 1
    assert (fine >= coarse).all()
    sub_x, sub_y = (PR[0] + (np.arange(256) + 0.5) * VOXEL[0] / 2, PR[1] + (np.arange(256) + 0.5) * VOXEL[1] / 2)
    sub = contains_xy(Polygon(leaf), *np.meshgrid(sub_x, sub_y, indexing='ij'))
    np.testing.assert_array_equal(fine, sub.reshape(128, 2, 128, 2).any((1, 3)))
    with pytest.raises(ValueError, match='supersample=0'):
        RasterizeFootprints(PR, VOXEL, supersample=0)


def _world_with_counts(indoor_world, tmp_path, counts):
    """A copy of the world's tables (the files linked) whose first annotations get the LiDAR counts ``counts``."""
    root = tmp_path / 'w'
    root.mkdir(parents=True)
    for entry in Path(indoor_world).iterdir():
        if entry.name != 'v1.0-mini':
            (root / entry.name).symlink_to(entry)
    shutil.copytree(Path(indoor_world) / 'v1.0-mini', root / 'v1.0-mini')
    path = root / 'v1.0-mini' / 'sample_annotation.json'
    anns = json.loads(path.read_text())
    for a, n in zip(anns, counts):
        a['num_lidar_pts'] = n
    path.write_text(json.dumps(anns))
    return root, anns


def test_annotations_no_point_hit_are_left_out_unless_asked(indoor_world, tmp_path):
    root, anns = _world_with_counts(indoor_world, tmp_path, [0, 0, 1])
    pairs = lambda ds: {(r['token'], t) for r in ds.infos for t in r['instance_tokens']}  # noqa: E731
    count = {(a['sample_token'], a['instance_token']): a['num_lidar_pts'] for a in anns}
    every = IndoorBEVDataset(root, split='mini_train', min_lidar_points=0)
    seen = IndoorBEVDataset(root, split='mini_train')  # the default, 1
    assert pairs(seen) == {p for p in pairs(every) if count[p] >= 1}
    assert {(a['sample_token'], a['instance_token']) for a in anns[:2]} <= pairs(every) - pairs(seen)
    two = IndoorBEVDataset(root, split='mini_train', min_lidar_points=2)
    assert pairs(two) == {p for p in pairs(every) if count[p] >= 2} != pairs(seen)
    root, _ = _world_with_counts(indoor_world, tmp_path / 'unknown', [-1])
    with pytest.raises(DataError, match=r'sample_annotation\.json: 1 annotations .* no num_lidar_pts count'):
        IndoorBEVDataset(root, split='mini_train')
    assert len(IndoorBEVDataset(root, split='mini_train', min_lidar_points=0))


def test_box_footprints_and_footprints_cropped_to_nothing():
    boxes = np.array([[0.5, -0.4, 0.5, 0.6, 1.2, 1.0, 0.7, 0, 0], [10.0, 0, 0.5, 1, 1, 1, 0, 0, 0],
                      [1.0, 1.0, 0.5, 0.01, 0.01, 1, 0, 0, 0]])
    res = dict(gt_boxes=boxes, gt_labels=np.array([2, 3, 4]), instance_tokens=np.array(['a', 'b', 'c'], object))
    out = RasterizeFootprints(PR, VOXEL, footprint='box')(res)
    assert out['footprints_dropped'] == 2 and list(out['instance_tokens']) == ['a']
    c, s = np.cos(0.7), np.sin(0.7)
    rect = Polygon([(0.5 + c * x - s * y, -0.4 + s * x + c * y) for x, y in
                    ((0.6, 0.3), (-0.6, 0.3), (-0.6, -0.3), (0.6, -0.3))])
    np.testing.assert_array_equal(out['gt_masks'][0], contains_xy(rect, *_cell_centres()))
    with pytest.raises(ValueError, match=r"footprint='disc'.*\('polygon', 'box'\)"):
        RasterizeFootprints(PR, VOXEL, footprint='disc')
    with pytest.raises(DataError, match='LoadFootprints'):
        RasterizeFootprints(PR, VOXEL)(dict(res, token='t'))


def _check_consistent(results, slack):
    """Every instance's points lie in its footprint, every footprint in its box (the BEV rectangle)."""
    checked = 0
    corners = np.asarray(results['gt_boxes'])
    from bevstack.geometry import box_corners
    for box, poly, tok_id in zip(box_corners(corners)[:, :4, :2], results['gt_polygons'], results['ids']):
        fp = unary_union([Polygon(r) for r in poly])
        assert fp.difference(Polygon(box).buffer(1e-4)).area < 1e-6
        pts = results['points'][results['points'][:, -1] == tok_id, :2]
        if len(pts):
            assert fp.buffer(slack).contains(MultiPoint(pts.tolist()))
            checked += 1
    assert checked >= 5


def _loaded(indoor_world, idx=0):
    ds = IndoorBEVDataset(indoor_world, split='mini_train')
    res = LoadFootprints()(_with_instance_ids(LoadLidarPoints()(ds.get_results(idx))))
    import json
    ids = {}
    for tok in res['instance_tokens']:
        doc = json.loads((Path(indoor_world) / 'samples/BEV_FOOTPRINT' / f'{tok}.json').read_text())
        ids[tok] = doc['id']
    res['ids'] = [ids[t] for t in res['instance_tokens']]
    return res


@pytest.mark.parametrize('flip_x,flip_y', [(True, False), (False, True)])
def test_flip_rotation_scale_keep_points_boxes_and_footprints_together(indoor_world, flip_x, flip_y):
    res = _loaded(indoor_world)
    _check_consistent(res, 0.06 + 2e-3)
    scale = 1.1
    out = GlobalRotScaleFlipBEV(rot_range=(0.9, 0.9), scale_range=(scale, scale), flip_x_prob=float(flip_x),
                                flip_y_prob=float(flip_y))(res)
    _check_consistent(out, scale * (0.06 + 2e-3))
    masks = RasterizeFootprints(PR, VOXEL)(dict(out))['gt_masks']
    assert masks.any(axis=(1, 2)).all()


def test_object_perturb_moves_box_points_and_footprint_without_overlaps(indoor_world):
    res = _loaded(indoor_world)
    before, points = np.asarray(res['gt_boxes']).copy(), np.asarray(res['points']).copy()
    np.random.seed(0)
    out = ObjectPerturb(translation_std=(0.1, 0.1), rot_range=(-0.5, 0.5), prob=1.0, margin=0.07)(res)
    moved = np.abs(out['gt_boxes'] - before).max(1) > 1e-9
    assert out['objects_perturbed'] == moved.sum() >= 1
    # the range noise puts some of a moved object's points just outside its box: they move with it too
    strays = [~points_in_boxes(points[points[:, -1] == res['ids'][g], :3].astype(np.float64), before[g:g + 1])[:, 0]
              for g in np.nonzero(moved)[0]]
    assert sum(map(np.sum, strays)) >= 1
    _check_consistent(out, 0.06 + 2e-3)
    grown = out['gt_boxes'][moved].copy()
    clash = bev_overlap(grown, out['gt_boxes']) & (np.abs(grown[:, None, :2] - out['gt_boxes'][None, :, :2]).sum(-1) > 0)
    assert not clash.any()


def test_object_perturb_where_no_move_is_accepted_leaves_the_scan_as_it_was(indoor_world):
    res = _loaded(indoor_world)
    points, boxes = np.asarray(res['points']).copy(), np.asarray(res['gt_boxes']).copy()
    np.random.seed(0)  # a 10 m margin: every move clashes with a neighbour, so none is accepted
    out = ObjectPerturb(prob=1.0, margin=10.0)(res)
    assert out['objects_perturbed'] == 0
    assert np.array_equal(out['points'], points) and np.array_equal(out['gt_boxes'], boxes)


def test_separating_axis_and_points_in_boxes():
    a = np.array([[0, 0, 0, 1, 2, 1, 0, 0, 0]], float)
    b = np.array([[1.05, 0, 0, 1, 0.2, 1, 0, 0, 0], [1.0, 1.3, 0, 1, 1, 1, np.pi / 4, 0, 0],
                  [1.6, 0.0, 0, 1, 1, 1, np.pi / 4, 0, 0], [1.8, 0.0, 0, 1, 1, 1, np.pi / 4, 0, 0]], float)
    # diamonds of half-diagonal 0.707: a gap of 0.093 above a's corner (1, 0.5), a tip 0.107 inside, 0.093 out
    assert bev_overlap(a, b).tolist() == [[True, False, True, False]]
    pts = np.array([[0.9, 0.4, 0.4], [1.1, 0, 0], [0, 0, 0.6]])
    assert points_in_boxes(pts, a)[:, 0].tolist() == [True, False, False]


def test_pipeline_collates_and_an_empty_scan_predicts_nothing(indoor_world, tmp_path):
    from bevstack.config import Config
    from bevstack.registry import DETECTORS
    import bevstack.models  # noqa: F401
    root = Path(__file__).parents[2]
    cfg = Config.fromfile(str(root / 'configs/indoorbev/indoorbev_tiny_synthetic.py'))
    ds = IndoorBEVDataset(indoor_world, split='mini_val', pipeline=cfg.test_pipeline)
    batch = lidar_collate([ds[0], ds[1]])
    assert len(batch['points']) == 2 and batch['gt_masks'][0].shape[1:] == (128, 128)
    assert batch['gt_masks'][0].dtype == torch.bool and len(batch['gt_masks'][0]) == len(batch['gt_labels'][0])
    torch.manual_seed(0)  # random weights: a fixed draw whose masks cover cells
    det = DETECTORS.build(cfg.model)
    losses = det(batch, mode='loss')
    assert all(torch.isfinite(v) for v in losses.values())
    det.head.score_threshold = det.head.overlap_threshold = 0.0  # every query kept unless the scan is empty
    batch['points'][1] = batch['points'][1][:0]
    out = det.eval()(batch, mode='predict')
    assert len(out[0]['labels']) > 0 and len(out[1]['labels']) == 0 and (out[1]['panoptic'] == -1).all()
