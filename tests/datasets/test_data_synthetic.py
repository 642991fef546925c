"""The info cache and dataset on the synthetic world (session fixtures ``synthetic_root`` and
``synthetic_info_path``): splits, frames against the devkit, boxes and trajectories on the
rasterized road under random BEV augmentation."""
import random

import numpy as np
import pytest

from bevstack.constants import CAMERAS, DETECTION_CLASSES
from bevstack.geometry import boxes_transform, ego_to_bev_pixels
from bevstack.datasets import NuScenesDataset, collate
from bevstack.datasets.info_cache import load_info_cache
from bevstack.registry import DATASETS

ROAD = dict(type='MapRasterizer', bev_range=(-30.0, -30.0, 30.0, 30.0), resolution=0.25,
            classes=('road',), class_layers=dict(road=('road_segment', 'lane')),
            contour_classes=())
NO_IMAGES = [dict(type='GlobalRotScaleFlipBEV', rot_range=(-3.14, 3.14)),
             dict(type='ObjectRangeFilter', box_range=(-28, -28, 28, 28)),
             dict(type='ObjectClassFilter', classes=('car',)), ROAD,
             dict(type='MotionTargets'), dict(type='FormatSample')]


@pytest.fixture(scope='module')
def nusc(synthetic_root):
    from nuscenes.nuscenes import NuScenes
    return NuScenes(version='v1.0-mini', dataroot=str(synthetic_root), verbose=False)


def test_cache_matches_the_devkit(synthetic_root, synthetic_info_path, nusc):
    infos, header = load_info_cache(synthetic_info_path, str(synthetic_root), 'v1.0-mini')
    assert len(infos) == len(nusc.sample) and header['version'] == 'v1.0-mini'
    assert [(r['scene_name'], r['timestamp']) for r in infos] == sorted(
        (r['scene_name'], r['timestamp']) for r in infos)
    for rec in infos[::5]:
        assert sorted(rec['cams']) == sorted(CAMERAS)
        anns = [nusc.get('sample_annotation', t) for t in nusc.get('sample', rec['token'])['anns']]
        back = boxes_transform(rec['gt_boxes'], rec['ego2global'])  # ego -> global again
        np.testing.assert_allclose(back[:, :3], [a['translation'] for a in anns], atol=1e-6)
        np.testing.assert_allclose(rec['gt_boxes'][:, 3:6], [a['size'] for a in anns])
        vel = np.array([nusc.box_velocity(a['token'])[:2] for a in anns])
        ok = ~np.isnan(vel).any(axis=1)
        np.testing.assert_allclose(back[ok, 7:9], vel[ok], atol=1e-6)
        assert (rec['velocity_valid'] == ok).all()


def test_splits_and_contract_samples(synthetic_dataset_cfg, synthetic_root):
    from nuscenes.utils.splits import create_splits_scenes
    cfg = dict(synthetic_dataset_cfg, pipeline=NO_IMAGES)
    train = DATASETS.build(cfg)
    val = DATASETS.build(dict(cfg, split='mini_val', test_mode=True))
    splits = create_splits_scenes()
    assert {r['scene_name'] for r in train.infos} <= set(splits['mini_train'])
    assert {r['scene_name'] for r in val.infos} <= set(splits['mini_val'])
    assert len(train) and len(val)
    order = train.get_scene_order()
    assert sum(len(idx) for _, idx in order) == len(train)
    batch = collate([train[0], train[len(train) - 1]])
    assert batch['gt_map'].shape == (2, 1, 240, 240) and batch['ego2img'].shape == (2, 6, 4, 4)
    assert len(batch['gt_boxes']) == 2 and len(batch['metas']) == 2


def test_cars_and_their_futures_stay_on_the_augmented_road(synthetic_dataset_cfg):
    args = {k: v for k, v in synthetic_dataset_cfg.items() if k not in ('type', 'pipeline')}
    ds = NuScenesDataset(**args, pipeline=NO_IMAGES)
    random.seed(0)
    on_road, fut_on_road = [], []
    for idx in range(0, len(ds), max(1, len(ds) // 8)):
        s = ds[idx]
        road = s['gt_map'][0].numpy()
        boxes, traj, mask = s['gt_boxes'].numpy(), s['gt_traj'].numpy(), s['gt_traj_mask'].numpy()
        assert not np.allclose(s['meta']['bev_aug'], np.eye(4))
        for pts, keep in ((boxes[:, :2], np.ones(len(boxes), bool)),
                          ((boxes[:, None, :2] + traj)[mask], None)):
            rc = np.round(ego_to_bev_pixels(pts.reshape(-1, 2), ROAD['bev_range'],
                                            ROAD['resolution'])).astype(int)
            inside = ((rc >= 0) & (rc < 240)).all(axis=1)
            hits = road[rc[inside, 0], rc[inside, 1]]
            (on_road if keep is not None else fut_on_road).extend(hits.tolist())
    assert len(on_road) >= 10 and len(fut_on_road) >= 10
    assert np.mean(on_road) > 0.9 and np.mean(fut_on_road) > 0.9
    assert DETECTION_CLASSES.index('car') == 0


def test_filled_layers_match_the_devkit_map_mask(synthetic_root, synthetic_info_path):
    """Our ped_crossing / road fill equals the devkit's ``get_map_mask`` (polygon layers, which
    it handles under shapely 2) up to its half-pixel offset: same frames, same cells."""
    from nuscenes.map_expansion.map_api import NuScenesMap
    from bevstack.datasets.transforms import MapRasterizer
    from bevstack.datasets.transforms.map_raster import load_location_geometry
    infos, _ = load_info_cache(synthetic_info_path, str(synthetic_root), 'v1.0-mini')
    rast = MapRasterizer(classes=('ped_crossing', 'road'), contour_classes=(),
                         class_layers=dict(ped_crossing=('ped_crossing',),
                                           road=('road_segment', 'lane')))
    maps, ious = {}, []
    for rec in infos[::4]:
        loc = rec['location']
        maps.setdefault(loc, NuScenesMap(dataroot=str(synthetic_root), map_name=loc))
        ours = rast.rasterize(load_location_geometry(str(synthetic_root), loc, rast.layers),
                              rec['ego2global'])
        e2g = rec['ego2global']
        yaw = np.degrees(np.arctan2(e2g[1, 0], e2g[0, 0]))
        theirs = maps[loc].get_map_mask((e2g[0, 3], e2g[1, 3], 30.0, 60.0), yaw,
                                        ['ped_crossing', 'road_segment', 'lane'], (200, 400))
        theirs = np.stack([theirs[0], theirs[1] | theirs[2]]).transpose(0, 2, 1)  # [y, x] -> [x, y]
        for ch in range(2):
            union = np.logical_or(ours[ch], theirs[ch]).sum()
            if union > 200:
                ious.append(np.logical_and(ours[ch], theirs[ch]).sum() / union)
    assert len(ious) >= 3 and min(ious) > 0.85, ious


def test_full_pipeline_with_rendered_images(synthetic_dataset_cfg, synthetic_root):
    """``synthetic_dataset_cfg`` as the other areas use it: images, map, targets, collate."""
    ds = DATASETS.build(synthetic_dataset_cfg)
    batch = collate([ds[0], ds[1]])
    h, w = batch['metas'][0]['img_shape']
    assert batch['img'].shape == (2, 6, 3, h, w) and batch['gt_map'].shape[1:] == (3, 200, 100)
    assert batch['img'].abs().sum() > 0 and batch['gt_map'].sum() > 0


def test_location_geometry_is_cached_and_grows(synthetic_root, synthetic_info_path):
    from bevstack.datasets.transforms.map_raster import load_location_geometry
    infos, _ = load_info_cache(synthetic_info_path, str(synthetic_root), 'v1.0-mini')
    loc = infos[0]['location']
    first = load_location_geometry(str(synthetic_root), loc, ['lane_divider'])
    assert load_location_geometry(str(synthetic_root), loc, ['lane_divider']) is first
    grown = load_location_geometry(str(synthetic_root), loc, ['walkway'])
    assert {'lane_divider', 'walkway'} <= set(grown.geoms) and len(grown.geoms['lane_divider'])


def test_augmented_ego2img_still_hits_the_rendered_objects(synthetic_dataset_cfg, synthetic_root):
    """Rendered images: after resize/crop/rotate/flip of the images and a BEV rotation/flip,
    each GT centre projected with the sample's ``ego2img`` shows the same colour as the raw
    image at its raw projection (measured: ~92 % agree; ignoring the augmentation: ~18 %)."""
    from bevstack.geometry import project_points
    base = {k: v for k, v in synthetic_dataset_cfg.items() if k not in ('type', 'pipeline')}
    raw = NuScenesDataset(**base, pipeline=[dict(type='LoadMultiViewImages'),
                                            dict(type='FormatSample')])
    aug = NuScenesDataset(**base, pipeline=[
        dict(type='LoadMultiViewImages'),
        dict(type='ResizeCropFlipImage', final_size=(96, 176), scale_range=(1.1, 1.1),
             crop_x_range=(0, 1), flip_prob=1.0, rot_range=(0.05, 0.05)),
        dict(type='GlobalRotScaleFlipBEV', rot_range=(-3, 3)), dict(type='FormatSample')])
    random.seed(0)
    agree = []
    for i in range(0, len(raw), 2):
        a, b = raw[i], aug[i]
        for cam in range(len(a['img'])):
            pix = []
            for s in (a, b):
                img = s['img'][cam].permute(1, 2, 0).numpy()
                uv, depth = project_points(s['ego2img'][cam].double().numpy(),
                                           s['gt_boxes'][:, :3].double().numpy())
                rc = np.round(uv[:, ::-1]).astype(int)
                ok = (depth > 2) & (rc >= 2).all(1) & (rc < np.array(img.shape[:2]) - 2).all(1)
                pix.append((img[np.clip(rc[:, 0], 0, img.shape[0] - 1),
                                np.clip(rc[:, 1], 0, img.shape[1] - 1)], ok))
            both = pix[0][1] & pix[1][1]
            agree += (np.abs(pix[0][0][both] - pix[1][0][both]).max(axis=1) < 40).tolist()
    assert len(agree) >= 30 and np.mean(agree) > 0.8, (len(agree), np.mean(agree))
