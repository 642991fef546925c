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
# 4 floats per point and no footprint files: the boxes are the footprints
_kitti_steps = {'LoadLidarPoints': dict(load_dim=4), 'LoadFootprints': None}
train_pipeline = ref('_base_.train_pipeline').edit(_kitti_steps)
test_pipeline = ref('_base_.test_pipeline').edit(_kitti_steps)
data = dict(train=dict(split='kitti_train'), val=dict(split='kitti_val'), test=dict(split='kitti_val'))
# box labels: no irregular-class figures (masks and box footprints are the same shapes here)
evaluation = dict(metrics=ref('_base_.evaluation.metrics').edit({'BEVMaskMetric': dict(irregular=())}))
