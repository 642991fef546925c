# The tiny IndoorBEV config with ObjectInsert (GT sampling, issue 26): objects of other training rooms pasted
# into each scan before the augmentations. Build the database first (training split only):
#   python tools/create_data.py gt_database --root data/indoor --split mini_train
# An option, not the default: no side-by-side training run has shown it helps or does no harm (docs/indoorbev.md).
from bevstack.config import ref

_base_ = ['./indoorbev_tiny_synthetic.py']

train_pipeline = [
    dict(type='LoadLidarPoints', load_dim=5, use_dims=(0, 1, 2, 3)),
    dict(type='LoadFootprints'),
    # movable classes only, K per class (ours)
    dict(type='ObjectInsert', classes=ref('class_names'),
         sample_groups=dict(table=1, chair=2, person=1, robot=1, misc=2),
         db_path='v1.0-mini/indoor_gt_database_mini_train.npz', min_points=5, margin=0.05, prob=1.0),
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
