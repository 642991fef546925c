# The tiny IndoorBEV model on a user's own scans in the KITTI object format (issue 26):
#   python tools/create_data.py kitti_indoor --root data/kitti_indoor      # velodyne/*.bin (N x 4), label_2/*.txt
# Box footprints (the labels are boxes), 4 floats per point, the kitti_train / kitti_val splits the tool writes.
# Set class_names (and num_classes) to your label types (the tool prints them); pc_range to your sensor's
# height: the default leaves out the floor of a sensor 0.45 m above it (as in the indoor world); `movable`: the
# indices of the classes ObjectPerturb moves.
from bevstack.config import ref

_base_ = ['./indoorbev_tiny_synthetic.py']

data_root = 'data/kitti_indoor'
version = 'v1.0-kitti'
footprint = 'box'
train_pipeline = [
    dict(type='LoadLidarPoints', load_dim=4, use_dims=(0, 1, 2, 3)),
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
    dict(type='LoadLidarPoints', load_dim=4, use_dims=(0, 1, 2, 3), point_cloud_range=ref('pc_range')),
    dict(type='RasterizeFootprints', point_cloud_range=ref('pc_range'),
         voxel_size=ref('model.point_encoder.voxel_size'), footprint=ref('footprint'),
         supersample=ref('footprint_supersample')),
    dict(type='FormatLidarSample'),
]
data = dict(train=dict(split='kitti_train'), val=dict(split='kitti_val'), test=dict(split='kitti_val'))
# box labels: no irregular-class figures (masks and box footprints are the same shapes here)
evaluation = dict(metrics=[dict(type='BEVMaskMetric', classes=ref('class_names'), point_cloud_range=ref('pc_range'),
                                voxel_size=ref('model.point_encoder.voxel_size'),
                                supersample=ref('footprint_supersample'))],
                  save_best='indoorbev/PQ')
