# The off-road world (python tools/create_data.py synthetic --world offroad --stereo --out data/offroad)
# as a drivable-region segmentation set: left camera, labels 0 bg / 1 road / 2 semi-road / 255 ignore,
# GT depth for the rejection (depth_source='sgbm' computes it from the pair instead).
from bevstack.config import ref

data_root = 'data/offroad'
version = 'v1.0-mini'
img_wh = (640, 480)  # (W, H) network input
depth_source = 'gt'

train_pipeline = [
    dict(type='LoadDrivableSample', with_label=True, depth_source=None),
    dict(type='SegResize', size=ref('img_wh')),
    dict(type='SegRandomFlip', prob=0.5),
    dict(type='FormatSegSample'),
]
test_pipeline = [
    dict(type='LoadDrivableSample', with_label=True, depth_source=ref('depth_source')),
    dict(type='SegResize', size=ref('img_wh')),
    dict(type='FormatSegSample'),
]
data = dict(
    samples_per_gpu=2,
    workers_per_gpu=0,
    train=dict(type='OffroadSegDataset', data_root=ref('data_root'), version=ref('version'),
               split='mini_train', pipeline=ref('train_pipeline')),
    val=dict(type='OffroadSegDataset', data_root=ref('data_root'), version=ref('version'),
             split='mini_val', pipeline=ref('test_pipeline'), test_mode=True),
    test=dict(type='OffroadSegDataset', data_root=ref('data_root'), version=ref('version'),
              split='mini_val', pipeline=ref('test_pipeline'), test_mode=True),
)
# the ENet class weights of the model's loss: label pixels of data.train, counted once and cached
model = dict(decode_head=dict(loss=dict(class_counts=dict(
    type='bevstack.datasets.offroad_seg:label_counts', data_root=ref('data_root'), version=ref('version'),
    split=ref('data.train.split')))))
evaluation = dict(metrics=[dict(type='DrivableSegMetric', merge=False)])
