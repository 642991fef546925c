# The demo model with the paper's detection decoder (Sec. III-C): QuantifyDetHead, its queries started
# at the peaks of a BEV centre heatmap (HeatmapQueryInit, TransFusion), Quantify self-attention among
# the queries, deformable cross-attention to the BEV, Hungarian matching gated at 4 m.
from bevstack.config import ref

_base_ = ['./quantify_r18_synthetic_tiny.py']

model = dict(heads=dict(det=dict(
    _delete_=True, type='QuantifyDetHead', pc_range=ref('pc_range'), embed_dims=64, num_query=100,
    num_layers=2, num_heads=4, ffn_dims=128, num_points=4, dropout=0.0,
    self_attn=dict(type='QuantifyAttention'), max_num=100, query_init=dict(type='HeatmapQueryInit'),
    post_center_range=(-61.2, -61.2, -10.0, 61.2, 61.2, 10.0),
    assigner=dict(cls_weight=2.0, reg_weight=0.25, max_center_dist=4.0))))

# The schedule its figures were measured with (docs/benchmarks.md): 8 epochs, the backbone at 0.1x lr. At the
# demo's 6 epochs with one lr for every part this head and the shared BEV collapse (mAP 0.001, map mIoU 0.12).
optimizer = dict(paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
runner = dict(max_epochs=8)
