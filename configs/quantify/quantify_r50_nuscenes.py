# Paper setting (Table I-IV): ResNet-50 + FPN, 200 x 200 BEV, 900 queries, 1600 x 900 input, nuScenes,
# AdamW + cosine, 24 epochs. The backbone starts from a local ImageNet checkpoint in torchvision format.
_base_ = ['../_base_/models/quantify_r50.py', '../_base_/datasets/nuscenes.py',
          '../_base_/schedules/adamw_cosine_24e.py', '../_base_/default_runtime.py']

model = dict(img_backbone=dict(init_cfg=dict(type='Pretrained', checkpoint='checkpoints/resnet50-0676ba61.pth')))
