# Seed 000's model on the robot world: ResNet-50 PointBeV, 20 x 20 m at 0.1 m, AdamW with a cosine schedule.
_base_ = ['../_base_/models/pointbev_semelev_r50.py', '../_base_/datasets/robot.py',
          '../_base_/schedules/adamw_cosine_24e.py', '../_base_/default_runtime.py']
