# Seed 000's model (Fig. 1): PointBeV's sparse view transform with a semantic and an elevation head.
# ResNet-50 + FPN -> CoarseFineSampler (valeoai/PointBeV configs/model/PointBeV.yaml: 2500 coarse +
# 2500 fine cells, 100 anchors, 9 x 9 patches, dense at validation, 8 pillar heights) ->
# SparseFeaturePulling -> 3-level BEVUNet -> SemanticBEVHead (5 navigability clusters) and
# ElevationBinHead (31 bins of 0.2 m over [-3.1, 3.1) m: the centres fall on -0.6 + k * 0.2, so the
# rig's floor, 0.6 m below the camera, is a bin centre; over [-3, 3) it was a bin edge and a perfect argmax
# classifier was 0.1 m off on every floor cell, docs/experiments/semelev_elevation.md).
# Grid: 20 x 20 m at 0.1 m = 200 x 200 cells.
# In training the UNet, heads and losses run on the sampled cells only (sparse_bev=True, PointBeV's sparse
# UNet); an unsampled neighbour reads the mean of its window's sampled cells (sparse_fill='mean', ours: with
# PointBeV's zero rule the dense inference did not learn, tiny demo mIoU 0.067; with the mean 0.465,
# docs/experiments/semelev_sparse_fill.md). Inference is dense (val_mode), the same weights.
from bevstack.config import ref

bev_size = (200, 200)
pc_range = (-10.0, -10.0, -0.5, 10.0, 10.0, 2.5)  # ego frame (z from the robot base); the pillars span z
num_clusters = 5

model = dict(
    type='CoarseFineBEVDetector',
    img_backbone=dict(type='ResNet', depth=50, out_indices=(1, 2, 3), frozen_stages=1, norm_eval=True),
    img_neck=dict(type='FPN', in_channels=[512, 1024, 2048], out_channels=256, num_outs=3),
    feat_level=0,
    sampler=dict(type='CoarseFineSampler', bev_size=ref('bev_size'), n_coarse=2500, n_fine=2500, n_anchor=100,
                 fine_patch_size=9, coarse_mode='rnd_pillars', val_mode='dense'),
    pulling=dict(type='SparseFeaturePulling', pc_range=ref('pc_range'), bev_size=ref('bev_size'), in_channels=256,
                 out_channels=128, n_heights=8),
    bev_backbone=dict(type='BEVUNet', in_channels=128, channels=(128, 128, 256), out_channels=128),
    heads=dict(sem=dict(type='SemanticBEVHead', in_channels=128, num_classes=ref('num_clusters'), mid_channels=64),
               # decode='quantile' (ours; the seed reads the argmax): the bin where the cumulative softmax reaches
               # 0.4, chosen on the demo world's val split with two training seeds; the model over-rates obstacles
               # and the median (0.5) paints 5.8 % of the floor as one. Tiny demo MAE ratio 0.843x -> 0.742x, held
               # out 0.872x -> 0.787x (docs/experiments/semelev_elevation.md, round 9)
               elev=dict(type='ElevationBinHead', in_channels=128, z_range=(-3.1, 3.1), n_bins=31,
                         mid_channels=64, decode='quantile', quantile=0.4)),
    sparse_bev=True,
    sparse_fill='mean',
    anchor_head='sem',
    flat_class=0,  # navigable_flat: anchors are the cells most likely something else
)
