"""ObjectInsert (GT sampling, issue 26) and its object database: the database holds exactly the points inside
each box, pasted objects never overlap the scan's boxes or each other, the scan's points inside a pasted box
are gone, and points / boxes / labels / tokens / footprints stay consistent through the rasteriser."""
import sys
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon
from shapely.ops import unary_union

from bevstack.datasets import DataError, IndoorBEVDataset
from bevstack.datasets.create_object_db import create_object_database
from bevstack.datasets.object_db import ObjectDatabase
from bevstack.datasets.transforms import Compose, LoadFootprints, LoadLidarPoints, ObjectInsert, RasterizeFootprints
from bevstack.datasets.transforms.lidar_aug import bev_overlap
from bevstack.datasets.transforms.object_insert import accept_candidates
from bevstack.geometry import box_corners, points_in_boxes

PR = (-3.2, -3.2, -0.35, 3.2, 3.2, 2.0)
GROUPS = dict(table=2, chair=3, person=2, robot=2, misc=3)
CLASSES = ('wall', 'door', 'table', 'chair', 'shelf', 'cabinet', 'person', 'robot', 'misc')


@pytest.fixture(scope='module')
def val_db(indoor_world, tmp_path_factory):
    """The database of the mini_val room, pasted into the mini_train room's scans (another room's objects)."""
    return create_object_database(str(indoor_world), split='mini_val',
                                  out=str(tmp_path_factory.mktemp('db') / 'db.npz'), progress=False)


def test_database_holds_the_points_inside_each_box_in_its_scan_frame(indoor_world, val_db):
    db = ObjectDatabase.load(val_db)
    ds = IndoorBEVDataset(indoor_world, split='mini_val')
    assert len(db) == sum(len(r['gt_boxes']) for r in ds.infos) and db.use_dims == (0, 1, 2, 3)
    assert set(db.sample_tokens) == {r['token'] for r in ds.infos}
    rec = ds.infos[1]
    pts = LoadLidarPoints()(ds.get_results(1))['points']
    own = np.nonzero(db.sample_tokens == rec['token'])[0]
    np.testing.assert_allclose(db.boxes[own], rec['gt_boxes'])
    assert list(db.names[own]) == [CLASSES[i] for i in rec['gt_labels']]
    counts = points_in_boxes(pts[:, :3].astype(np.float64), rec['gt_boxes']).sum(0)
    np.testing.assert_array_equal(db.num_points[own], counts)
    got, owner, rings = db.gather(own)
    assert points_in_boxes(got[:, :3].astype(np.float64), db.boxes[own])[np.arange(len(got)), owner].all()
    assert all(len(r) >= 1 for r in rings)


def _train_scan(indoor_world, idx=0):
    ds = IndoorBEVDataset(indoor_world, split='mini_train')
    return Compose([dict(type='LoadLidarPoints'), dict(type='LoadFootprints')])(ds.get_results(idx))


def test_insert_pastes_without_overlap_and_keeps_everything_consistent(indoor_world, val_db):
    res = _train_scan(indoor_world)
    before_pts, before_boxes = res['points'].copy(), res['gt_boxes'].copy()
    g0 = len(before_boxes)
    np.random.seed(1)
    out = ObjectInsert(CLASSES, GROUPS, db_path=val_db, margin=0.05)(res)
    k = out['objects_inserted']
    assert k >= 2, 'the other room has objects that fit'
    boxes, new = out['gt_boxes'], out['gt_boxes'][g0:]
    assert len(boxes) == len(out['gt_labels']) == len(out['instance_tokens']) == len(out['gt_polygons']) == g0 + k
    np.testing.assert_array_equal(boxes[:g0], before_boxes)
    assert set(CLASSES[i] for i in out['gt_labels'][g0:]) <= set(GROUPS)
    assert not bev_overlap(new, before_boxes).any()
    assert not (bev_overlap(new, new) & ~np.eye(k, dtype=bool)).any()
    # the scan's points inside a pasted box are gone; what is left inside it is the object's own points
    db = ObjectDatabase.load(val_db)
    idx = np.abs(new[:, None] - db.boxes[None]).sum(-1).argmin(1)  # an instance is in both scans of its room
    np.testing.assert_allclose(db.boxes[idx], new)
    assert list(db.instance_tokens[idx]) == list(out['instance_tokens'][g0:])
    inside_new = points_in_boxes(out['points'][:, :3].astype(np.float64), new).sum(0)
    np.testing.assert_array_equal(inside_new, db.num_points[idx])
    kept = ~points_in_boxes(before_pts[:, :3].astype(np.float64), new).any(1)
    assert len(out['points']) == kept.sum() + db.num_points[idx].sum()
    for box, poly in zip(box_corners(new)[:, :4, :2], out['gt_polygons'][g0:]):  # pasted footprints in their boxes
        assert unary_union([Polygon(r) for r in poly]).difference(Polygon(box).buffer(1e-4)).area < 1e-6
    masks = RasterizeFootprints(PR, (0.05, 0.05))(dict(out))
    assert len(masks['gt_masks']) == len(masks['gt_labels']) == len(masks['gt_polygons'])


def test_insert_never_draws_the_scans_own_instances_and_respects_min_points(indoor_world, tmp_path):
    db_path = create_object_database(str(indoor_world), split='mini_train', out=str(tmp_path / 'train.npz'),
                                     progress=False)
    res = _train_scan(indoor_world)  # the room's objects are static: every db entry is an instance of the scan
    out = ObjectInsert(CLASSES, GROUPS, db_path=db_path)(res)
    assert out['objects_inserted'] == 0 and len(out['gt_boxes']) == len(res['gt_boxes'])
    db = ObjectDatabase.load(db_path)
    op = ObjectInsert(CLASSES, dict(chair=50), db_path=db_path, min_points=10 ** 6)
    assert len(op._draw(db, dict(token='x', instance_tokens=[]))) == 0


def test_accept_candidates_by_hand():
    box = lambda x, y, yaw=0.0: [x, y, 0.5, 0.4, 0.4, 1.0, yaw, 0, 0]  # noqa: E731
    existing = np.array([box(2.0, 0.0)])
    cand = np.array([box(2.3, 0.0),      # overlaps the existing box: refused
                     box(0.0, 2.0),      # free: accepted
                     box(0.2, 2.2),      # clashes with the accepted one: refused
                     box(0.45, 2.45),    # clashes only with the refused 2: refused (conservative), no overlap
                     box(0.1, 0.0),      # covers the sensor: refused
                     box(-2.0, -2.0, 0.8)])  # free
    assert accept_candidates(cand, existing, 0.05).tolist() == [False, True, False, False, False, True]
    assert accept_candidates(cand, existing[:0], 0.05).tolist() == [True, True, False, False, False, True]
    assert accept_candidates(cand[:0], existing, 0.05).shape == (0,)


def test_bad_database_and_bad_arguments_are_named(indoor_world, val_db, tmp_path):
    res = _train_scan(indoor_world)
    with pytest.raises(DataError, match=r'nope\.npz does not exist.*create_data\.py gt_database'):
        ObjectInsert(CLASSES, GROUPS, db_path=str(tmp_path / 'nope.npz'))(dict(res))
    three = dict(res, points=res['points'][:, :3])
    with pytest.raises(DataError, match=r'db\.npz holds points with the scan columns \(0, 1, 2, 3\).*3 columns'):
        ObjectInsert(CLASSES, GROUPS, db_path=val_db)(three)
    with pytest.raises(ValueError, match=r"\['sofa'\]"):
        ObjectInsert(CLASSES, dict(sofa=2))
    np.savez(tmp_path / 'bad.npz', points=np.zeros((1, 4), np.float32))
    with pytest.raises(DataError, match=r'bad\.npz lacks the arrays'):
        ObjectDatabase.load(str(tmp_path / 'bad.npz'))


def test_create_data_cli_writes_the_default_database(indoor_world, tmp_path):
    sys.path.insert(0, str(Path(__file__).parents[2] / 'tools'))
    import create_data
    out = tmp_path / 'cli.npz'
    assert create_data.main(['gt_database', '--root', str(indoor_world), '--split', 'mini_val', '--out', str(out)]) == 0
    assert len(ObjectDatabase.load(str(out))) > 0


def test_the_insert_config_pastes_objects_through_the_whole_train_pipeline(indoor_world, tmp_path):
    import shutil
    from bevstack.config import Config
    from bevstack.engine import build_dataset
    from bevstack.engine.build import register_builtins
    register_builtins()
    root = tmp_path / 'world'
    shutil.copytree(indoor_world, root)
    cfg = Config.fromfile(str(Path(__file__).parents[2] / 'configs/indoorbev/indoorbev_tiny_synthetic_insert.py'))
    cfg.data.train.data_root = str(root)
    ds = build_dataset(cfg.data, 'train')
    with pytest.raises(DataError, match='indoor_gt_database_mini_train.npz does not exist'):
        ds[0]
    # the fixture's one training room only holds the scan's own instances: use the other room's objects
    create_object_database(str(root), split='mini_val', out=str(root / 'v1.0-mini/indoor_gt_database_mini_train.npz'),
                           progress=False)
    np.random.seed(0)
    sample = ds[0]
    assert len(sample['gt_masks']) == len(sample['gt_labels']) == len(sample['gt_boxes'])
    assert sample['meta']['objects_inserted'] >= 1
