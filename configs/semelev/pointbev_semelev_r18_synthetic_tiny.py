# The CPU-size twin of pointbev_semelev_r50_robot.py: ResNet-18 + a 32-channel FPN, the same 200 x 200
# grid and sampling budget (2500 coarse + 2500 fine cells), small UNet and heads, the CPU demo schedule.
_base_ = ['../_base_/models/pointbev_semelev_r50.py', '../_base_/datasets/robot.py',
          '../_base_/schedules/cpu_demo.py', '../_base_/default_runtime.py']

model = dict(
    img_backbone=dict(_delete_=True, type='ResNet', depth=18, out_indices=(1, 2), frozen_stages=-1, norm_eval=False,
                      init_cfg=None),
    img_neck=dict(in_channels=[128, 256], out_channels=32, num_outs=2),
    pulling=dict(in_channels=32, out_channels=32, n_heights=8),
    bev_backbone=dict(in_channels=32, channels=(32, 48, 64), out_channels=32),
    heads=dict(sem=dict(in_channels=32, mid_channels=32), elev=dict(in_channels=32, mid_channels=32)),
)
