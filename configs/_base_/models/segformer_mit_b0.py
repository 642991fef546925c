# SegFormer-B0 (MiT-B0 encoder + all-MLP decoder, E = 256) for drivable-region segmentation: 3
# classes (background, road, semi-road), ENet-weighted CE (counts from the dataset config), and
# the depth-based plane rejection of shared/seeds/002 Algorithm 1 at test time (docs/drivable.md).
# Pretrained: backbone.init_cfg=dict(type='Pretrained', checkpoint='mit_b0.pth') (NVlabs names).
model = dict(
    type='ImageSegmentor',
    backbone=dict(type='MixVisionTransformer', arch='b0', drop_path_rate=0.1, init_cfg=None),
    decode_head=dict(
        type='SegFormerHead', in_channels=[32, 64, 160, 256], num_classes=3, embed_dim=256, dropout=0.1,
        # class_counts: the train split's label pixels, set by the dataset base (offroad_seg.py)
        loss=dict(type='WeightedCrossEntropyLoss', class_weight='enet', ignore_index=255, class_counts=None)),
    rejection=dict(type='DepthPlaneRejection', d_threshold=0.05, n_points=100, i_max=200,
                   h_threshold=0.1, h_per_metre=0.01, pixel_stride=4, seed=0),
)
