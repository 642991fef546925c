# SegFormer-B3 (MiT-B3 encoder, E = 768 decoder): the seed's model (shared/seeds/002), 47.2 M
# parameters with the 3-class head (the seed's "64 million" is B4's count: docs/drivable.md).
_base_ = ['./segformer_mit_b0.py']

model = dict(
    backbone=dict(arch='b3'),
    decode_head=dict(in_channels=[64, 128, 320, 512], embed_dim=768),
)
