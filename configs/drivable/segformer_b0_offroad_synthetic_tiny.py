# The CPU demo of issue 25 (python tools/demo.py --task drivable): SegFormer-B0 on a small off-road
# world (work_dirs/demo_drivable/world) at 256 x 192, a short schedule sized for 2 CPU cores.
_base_ = ['../_base_/models/segformer_mit_b0.py', '../_base_/datasets/offroad_seg.py',
          '../_base_/schedules/segformer_poly_160k.py', '../_base_/default_runtime.py']

data_root = 'work_dirs/demo_drivable/world'
img_wh = (256, 192)
data = dict(samples_per_gpu=4)

optimizer = dict(lr=1e-3, paramwise_cfg=dict(custom_keys={'decode_head': dict(lr_mult=1.0)}))
lr_config = dict(warmup_iters=20, warmup_ratio=0.1, min_lr_ratio=0.01)
grad_clip = dict(max_norm=10, norm_type=2)
runner = dict(max_epochs=12, max_iters=None)
val_interval = 12
checkpoint_config = dict(interval=12, iter_interval=0)
