# The robot world (python tools/create_data.py synthetic --world robot --out data/robot, then
# python tools/create_bev_labels.py --dataroot data/robot --version v1.0-mini): 4 cameras, BEV labels
# 20 x 20 m at 0.1 m; splits train / val / test from DATAROOT/v1.0-mini/splits.json (seed 000 Sec. III-D).
from bevstack.config import ref

dataset_type = 'RobotBEVDataset'
data_root = 'data/robot'
version = 'v1.0-mini'
label_dir = 'bev_labels'
img_norm = dict(type='NormalizeImages', mean=(123.675, 116.28, 103.53), std=(58.395, 57.12, 57.375))

train_pipeline = [
    dict(type='LoadMultiViewImages'),
    dict(type='PhotometricDistortion', prob=0.3),
    ref('img_norm'),
    dict(type='LoadBEVLabels', label_dir=ref('label_dir')),
    dict(type='RotateFlipBEVLabels', rotations=(0, 90, 180, 270), flip_x=0.5, flip_y=0.5),
    dict(type='FormatSemElev'),
]
test_pipeline = [
    dict(type='LoadMultiViewImages'),
    ref('img_norm'),
    dict(type='LoadBEVLabels', label_dir=ref('label_dir')),
    dict(type='FormatSemElev'),
]
_split = dict(type=ref('dataset_type'), data_root=ref('data_root'), version=ref('version'), label_dir=ref('label_dir'))
data = dict(
    samples_per_gpu=2,
    workers_per_gpu=0,
    train=dict(_split, split='train', pipeline=ref('train_pipeline')),
    val=dict(_split, split='val', pipeline=ref('test_pipeline'), test_mode=True),
    test=dict(_split, split='test', pipeline=ref('test_pipeline'), test_mode=True),
)
# median_baseline='train': the per-cell train-median elevation of the dataset's label_dir, scored beside the
# model (MAE_median_baseline_*)
evaluation = dict(metrics=[dict(type='SemanticElevationMetric', num_classes=5, median_baseline='train')],
                  save_best='semelev/mIoU_out')  # val is a val-only environment
