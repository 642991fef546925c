# Real nuScenes (v1.0-trainval), the paper's full-resolution camera pipeline: 6 x 1600x900
# images, BEVerse-style BEV augmentation, map targets over x +-30 m, y +-15 m at 0.15 m.
# Point data_root at the directory holding v1.0-trainval/, samples/ and maps/expansion/.
# The pipelines and splits refer to the top-level values (ref), so a child config (synthetic_tiny.py)
# or an override (--cfg-options img_size=...) changes each of them in one place.
from bevstack.config import ref

dataset_type = 'NuScenesDataset'
data_root = 'data/nuscenes'
version = 'v1.0-trainval'
class_names = ['car', 'truck', 'bus', 'trailer', 'construction_vehicle', 'pedestrian',
               'motorcycle', 'bicycle', 'traffic_cone', 'barrier']
img_size = (900, 1600)  # (H, W) network input: full resolution
box_range = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
map_raster = dict(type='MapRasterizer', bev_range=(-30.0, -15.0, 30.0, 15.0), resolution=0.15,
                  classes=('divider', 'ped_crossing', 'boundary'), thickness=3)
img_norm = dict(type='NormalizeImages', mean=(123.675, 116.28, 103.53),
                std=(58.395, 57.12, 57.375))

_targets = [  # the steps after the image ones, the same in training and test
    dict(type='ObjectRangeFilter', box_range=ref('box_range')),
    dict(type='ObjectClassFilter'),
    ref('map_raster'),
    dict(type='MotionTargets', fut_steps=12, past_steps=4),
    dict(type='FormatSample'),
]
train_pipeline = [
    dict(type='LoadMultiViewImages'),
    dict(type='ResizeCropFlipImage', final_size=ref('img_size'), scale_range=(1.0, 1.1),
         crop_x_range=(0.0, 1.0), crop_y_range=(0.9, 1.0), flip_prob=0.0),
    dict(type='PhotometricDistortion'),
    ref('img_norm'),
    dict(type='GlobalRotScaleFlipBEV', rot_range=(-0.3927, 0.3927), scale_range=(0.95, 1.05),
         flip_x_prob=0.5, flip_y_prob=0.5),
] + _targets
test_pipeline = [
    dict(type='LoadMultiViewImages'),
    dict(type='ResizeCropFlipImage', final_size=ref('img_size')),
    ref('img_norm'),
] + _targets

_split = dict(type=ref('dataset_type'), data_root=ref('data_root'), version=ref('version'),
              classes=ref('class_names'))
data = dict(
    samples_per_gpu=1,
    workers_per_gpu=4,
    train=dict(_split, split='train', pipeline=ref('train_pipeline')),
    val=dict(_split, split='val', pipeline=ref('test_pipeline'), test_mode=True),
    test=dict(_split, split='val', pipeline=ref('test_pipeline'), test_mode=True),
)

# The leaderboard metrics of every nuScenes-format dataset (docs/evaluation.md); the map metric's
# raster is the dataset's map_raster.
evaluation = dict(metrics=[dict(type='NuScenesDetectionMetric'), dict(type='BEVMapSegMetric'),
                           dict(type='MotionMetric')],
                  save_best='det/NDS')
