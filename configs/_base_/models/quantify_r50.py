# The paper's model (Sec. III, Fig. 1): ResNet-50 + FPN -> Quantify Transformer BEV encoder
# (200 x 200 BEV over +-51.2 m) -> detection (900 queries), map segmentation and GRU motion heads.
# The input size is the dataset's `img_size` (configs/_base_/datasets/nuscenes.py).
from bevstack.config import ref

pc_range = (-51.2, -51.2, -5.0, 51.2, 51.2, 3.0)  # the BEV grid's extent: every part below refers to it

model = dict(
    type='MultiTaskBEVDetector',
    img_backbone=dict(type='ResNet', depth=50, out_indices=(1, 2, 3), frozen_stages=1, norm_eval=True,
                      init_cfg=None),  # experiment configs point init_cfg at a local ImageNet checkpoint
    img_neck=dict(type='FPN', in_channels=[512, 1024, 2048], out_channels=256, num_outs=4),
    bev_encoder=dict(
        type='QuantifyBEVEncoder', embed_dims=256, bev_h=200, bev_w=200,
        pc_range=ref('pc_range'), num_layers=6, num_points_in_pillar=4,
        self_attn=dict(type='QuantifyAttention', num_heads=8),
        cross_attn=dict(type='SpatialCrossAttention', num_points=8, num_heads=8),
        ffn_dims=512, num_cams=6, num_levels=4, dropout=0.1),
    heads=dict(
        det=dict(type='QuantifyDetHead', pc_range=ref('pc_range'), embed_dims=256,
                 num_query=900, num_layers=6, num_heads=8, ffn_dims=512, num_points=4, dropout=0.1,
                 self_attn=dict(type='QuantifyAttention'), max_num=300,
                 post_center_range=(-61.2, -61.2, -10.0, 61.2, 61.2, 10.0),
                 code_weights=(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2),
                 loss_cls=dict(type='FocalLoss', alpha=0.25, gamma=2.0, loss_weight=2.0),
                 loss_bbox=dict(type='L1Loss', loss_weight=0.25),
                 assigner=dict(cls_weight=2.0, reg_weight=0.25)),
        map=dict(type='BEVMapSegHead', pc_range=ref('pc_range'), in_channels=256,
                 mid_channels=128, map_range=(-30.0, -15.0, 30.0, 15.0), map_size=(400, 200),
                 num_upsample=2),
        motion=dict(type='GRUMotionHead', pc_range=ref('pc_range'), query_dims=256,
                    bev_channels=256, hidden_dims=256, num_modes=6, fut_steps=12)),
    task_weights=dict(det=1.0, map=1.0, motion=0.5),
)
