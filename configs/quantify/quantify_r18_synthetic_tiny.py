# Demo-size model: ResNet-18 + 2-level FPN (64 ch), 100 x 100 BEV over +-40 m (0.8 m cells) with 2 pillar
# heights (z = 0 m and 2 m), one encoder layer, 100 queries over 2 decoder layers, 352 x 192 images:
# trains on 2 CPU cores in minutes (~2 s per sample per step on one core, docs/benchmarks_heads.md).
# 100 x 100 BEV tokens is where the attention form matters: standard self-attention over 10k tokens
# costs ~26 GFLOPs, Quantify attention ~0.3 (the Table IV ablation twin is *_std_attn.py).
_base_ = ['../_base_/datasets/synthetic_tiny.py', '../_base_/schedules/cpu_demo.py',
          '../_base_/default_runtime.py']

input_size = (192, 352)  # (H, W); the dataset config decides the real size

model = dict(
    type='MultiTaskBEVDetector',
    img_backbone=dict(type='ResNet', depth=18, out_indices=(2, 3), frozen_stages=-1, norm_eval=False,
                      init_cfg=None),
    img_neck=dict(type='FPN', in_channels=[256, 512], out_channels=64, num_outs=2),
    bev_encoder=dict(
        type='QuantifyBEVEncoder', embed_dims=64, bev_h=100, bev_w=100,
        pc_range=(-40.0, -40.0, -1.0, 40.0, 40.0, 3.0), num_layers=1, num_points_in_pillar=2,
        self_attn=dict(type='QuantifyAttention', num_heads=4),
        cross_attn=dict(type='SpatialCrossAttention', num_points=4, num_heads=4),
        ffn_dims=128, num_cams=6, num_levels=2, dropout=0.0),
    heads=dict(
        det=dict(type='QuantifyDetHead', pc_range=(-40.0, -40.0, -1.0, 40.0, 40.0, 3.0), embed_dims=64,
                 num_query=100, num_layers=2, num_heads=4, ffn_dims=128, num_points=4, dropout=0.0,
                 self_attn=dict(type='QuantifyAttention'), max_num=100,
                 post_center_range=(-45.0, -45.0, -10.0, 45.0, 45.0, 10.0)),
        map=dict(type='BEVMapSegHead', pc_range=(-40.0, -40.0, -1.0, 40.0, 40.0, 3.0), in_channels=64,
                 mid_channels=32, map_range=(-30.0, -15.0, 30.0, 15.0), map_size=(400, 200),
                 num_upsample=3),
        motion=dict(type='GRUMotionHead', pc_range=(-40.0, -40.0, -1.0, 40.0, 40.0, 3.0), query_dims=64,
                    bev_channels=64, hidden_dims=64, num_modes=6, fut_steps=12)),
    task_weights=dict(det=1.0, map=1.0, motion=0.5),
)
