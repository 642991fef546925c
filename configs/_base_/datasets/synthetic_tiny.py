# The synthetic nuScenes-format world (python tools/create_data.py synthetic --out data/synthetic)
# with small images for the CPU demo.  Same dataset class and transforms as real nuScenes.
_base_ = ['./nuscenes.py']

data_root = 'data/synthetic'
version = 'v1.0-mini'
img_size = (128, 224)  # (H, W) network input
box_range = [-51.2, -51.2, -5.0, 51.2, 51.2, 3.0]
map_raster = dict(type='MapRasterizer', bev_range=(-30.0, -15.0, 30.0, 15.0), resolution=0.3,
                  classes=('divider', 'ped_crossing', 'boundary'), thickness=2)
img_norm = dict(type='NormalizeImages', mean=(123.675, 116.28, 103.53),
                std=(58.395, 57.12, 57.375))

train_pipeline = [
    dict(type='LoadMultiViewImages'),
    dict(type='ResizeCropFlipImage', final_size=img_size, scale_range=(1.0, 1.05),
         crop_x_range=(0.0, 1.0), crop_y_range=(0.9, 1.0)),
    dict(type='PhotometricDistortion', prob=0.3),
    img_norm,
    dict(type='GlobalRotScaleFlipBEV', rot_range=(-0.2, 0.2), scale_range=(0.97, 1.03),
         flip_x_prob=0.0, flip_y_prob=0.5),
    dict(type='ObjectRangeFilter', box_range=box_range),
    dict(type='ObjectClassFilter'),
    map_raster,
    dict(type='MotionTargets', fut_steps=12, past_steps=4),
    dict(type='FormatSample'),
]
test_pipeline = [
    dict(type='LoadMultiViewImages'),
    dict(type='ResizeCropFlipImage', final_size=img_size),
    img_norm,
    dict(type='ObjectRangeFilter', box_range=box_range),
    dict(type='ObjectClassFilter'),
    map_raster,
    dict(type='MotionTargets', fut_steps=12, past_steps=4),
    dict(type='FormatSample'),
]

data = dict(
    samples_per_gpu=2,
    workers_per_gpu=0,
    train=dict(data_root=data_root, version=version, split='mini_train',
               pipeline=train_pipeline),
    val=dict(data_root=data_root, version=version, split='mini_val', pipeline=test_pipeline),
    test=dict(data_root=data_root, version=version, split='mini_val', pipeline=test_pipeline),
)
