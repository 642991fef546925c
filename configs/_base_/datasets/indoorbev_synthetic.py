# The indoor world (python tools/create_data.py synthetic --world indoor --out data/indoor --rooms 8
# --scans-per-room 10) for IndoorBEV (issue 26): LIDAR_TOP scans (x, y, z, intensity, line; the model reads 4),
# true footprint polygons rasterised last on the model's grid (footprint='box': the rotated boxes, the seed's
# real labels). GT = the objects at least one LiDAR point hit (IndoorBEVDataset's min_lidar_points=1, nuScenes'
# rule; docs/experiments/indoorbev_r11_unseen_objects.md). Needs pc_range and model.point_encoder.voxel_size.
from bevstack.config import ref

data_root = 'data/indoor'
version = 'v1.0-mini'
class_names = ('wall', 'door', 'table', 'chair', 'shelf', 'cabinet', 'person', 'robot', 'misc')
footprint = 'polygon'
footprint_supersample = 1  # RasterizeFootprints: 1 = a cell is inside when its centre is
movable = (2, 3, 6, 7, 8)  # table, chair, person, robot, misc: ObjectPerturb moves these (ours)

train_pipeline = [
    dict(type='LoadLidarPoints', load_dim=5, use_dims=(0, 1, 2, 3)),
    dict(type='LoadFootprints'),
    dict(type='GlobalRotScaleFlipBEV', rot_range=(-3.14159, 3.14159), scale_range=(0.95, 1.05),
         flip_x_prob=0.5, flip_y_prob=0.5),
    dict(type='ObjectPerturb', translation_std=(0.1, 0.1), rot_range=(-0.3, 0.3), prob=0.5, labels=ref('movable')),
    dict(type='RangeDropout', max_rate=0.3, ref_range=5.0, prob=0.5),
    dict(type='PointJitter', sigma=0.01, clip=0.03),
    dict(type='PointsRangeFilter', point_cloud_range=ref('pc_range')),
    dict(type='RasterizeFootprints', point_cloud_range=ref('pc_range'),
         voxel_size=ref('model.point_encoder.voxel_size'), footprint=ref('footprint'),
         supersample=ref('footprint_supersample')),
    dict(type='FormatLidarSample'),
]
test_pipeline = [
    dict(type='LoadLidarPoints', load_dim=5, use_dims=(0, 1, 2, 3), point_cloud_range=ref('pc_range')),
    dict(type='LoadFootprints'),
    dict(type='RasterizeFootprints', point_cloud_range=ref('pc_range'),
         voxel_size=ref('model.point_encoder.voxel_size'), footprint=ref('footprint'),
         supersample=ref('footprint_supersample')),
    dict(type='FormatLidarSample'),
]
data = dict(
    samples_per_gpu=2,
    workers_per_gpu=0,
    train=dict(type='IndoorBEVDataset', data_root=ref('data_root'), version=ref('version'), split='mini_train',
               classes=ref('class_names'), pipeline=ref('train_pipeline')),
    val=dict(type='IndoorBEVDataset', data_root=ref('data_root'), version=ref('version'), split='mini_val',
             classes=ref('class_names'), pipeline=ref('test_pipeline'), test_mode=True),
    test=dict(type='IndoorBEVDataset', data_root=ref('data_root'), version=ref('version'), split='mini_val',
              classes=ref('class_names'), pipeline=ref('test_pipeline'), test_mode=True),
)
# irregular classes: mIoU of the masks vs of the predicted boxes' footprints (issue 26, section 5)
evaluation = dict(metrics=[dict(type='BEVMaskMetric', classes=ref('class_names'), irregular=('table', 'chair', 'person', 'misc'),
                                point_cloud_range=ref('pc_range'), voxel_size=ref('model.point_encoder.voxel_size'),
                                supersample=ref('footprint_supersample'))],
                  save_best='indoorbev/PQ')
