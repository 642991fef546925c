# The synthetic nuScenes-format world (python tools/create_data.py synthetic --out data/synthetic)
# with small images for the CPU demo.  Same dataset class and transforms as real nuScenes: the
# pipelines are nuscenes.py's, which refer to the values set here (img_size, map_raster).
from bevstack.config import ref

_base_ = ['./nuscenes.py']

data_root = 'data/synthetic'
version = 'v1.0-mini'
img_size = (128, 224)  # (H, W) network input
map_raster = dict(resolution=0.3, thickness=2)  # merged into nuscenes.py's: same range and classes

# milder augmentation than on real nuScenes, and no BEV flip along x
train_pipeline = ref('_base_.train_pipeline').edit({
    'ResizeCropFlipImage': dict(scale_range=(1.0, 1.05)),
    'PhotometricDistortion': dict(prob=0.3),
    'GlobalRotScaleFlipBEV': dict(rot_range=(-0.2, 0.2), scale_range=(0.97, 1.03), flip_x_prob=0.0),
})

data = dict(
    samples_per_gpu=2,
    workers_per_gpu=0,
    train=dict(split='mini_train'),
    val=dict(split='mini_val'),
    test=dict(split='mini_val'),
)
