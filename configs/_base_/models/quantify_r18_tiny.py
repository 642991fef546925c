# Demo-size model: ResNet-18 + 4-level FPN (64 ch, strides 4/8/16/32), 100 x 100 BEV over +-51.2 m (1.02 m
# cells, the dataset's box_range) with 2 pillar heights (z = 0 m and 2 m), one encoder layer, the dense
# CenterDetHead (a centre heatmap learns in minutes where Hungarian-matched queries do not:
# docs/benchmarks.md) and a 200 x 100 map raster (0.3 m, the synthetic dataset's map_raster): it trains on
# 2 CPU cores in minutes. The stride-4/8 levels give the lifting finer image rows, the ground-contact
# depth cues the detection and map scores need (docs/benchmarks_engine.md).
# 100 x 100 BEV tokens is where the attention form matters: standard self-attention is quadratic in the
# tokens, Quantify attention linear (docs/benchmarks.md; the Table IV ablation twin is *_std_attn.py).
from bevstack.config import ref

pc_range = (-51.2, -51.2, -1.0, 51.2, 51.2, 3.0)  # the BEV grid's extent: every part below refers to it

model = dict(
    type='MultiTaskBEVDetector',
    img_backbone=dict(type='ResNet', depth=18, out_indices=(0, 1, 2, 3), frozen_stages=-1, norm_eval=False,
                      init_cfg=None),
    img_neck=dict(type='FPN', in_channels=[64, 128, 256, 512], out_channels=64, num_outs=4),
    bev_encoder=dict(
        type='QuantifyBEVEncoder', embed_dims=64, bev_h=100, bev_w=100,
        pc_range=ref('pc_range'), num_layers=1, num_points_in_pillar=2,
        self_attn=dict(type='QuantifyAttention', num_heads=4),
        cross_attn=dict(type='SpatialCrossAttention', num_points=2, num_heads=4),
        ffn_dims=128, num_cams=6, num_levels=4, dropout=0.0),
    heads=dict(
        det=dict(type='CenterDetHead', pc_range=ref('pc_range'), in_channels=64,
                 mid_channels=64, num_convs=2, max_num=100, conv_precision='bf16',
                 post_center_range=(-61.2, -61.2, -10.0, 61.2, 61.2, 10.0)),
        map=dict(type='BEVMapSegHead', pc_range=ref('pc_range'), in_channels=64,
                 mid_channels=64, map_range=(-30.0, -15.0, 30.0, 15.0), map_size=(200, 100),
                 num_upsample=2),
        motion=dict(type='GRUMotionHead', pc_range=ref('pc_range'), query_dims=64,
                    bev_channels=64, hidden_dims=64, num_modes=6, fut_steps=12)),
    task_weights=dict(det=1.0, map=1.0, motion=0.5),
    # backbone + FPN (and the det head's 3x3 convs: conv_precision) under bfloat16 autocast where the
    # CPU/GPU has native bf16 (fp32 elsewhere): faster convolutions, so more iterations fit the demo's
    # time budget (docs/models.md)
    img_precision='bf16',
)
