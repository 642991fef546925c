# IndoorBEV (issue 26): one LiDAR scan -> AxisFusionPCCN -> SwinBEVBackbone (Swin-T-like, ours) -> BEVUpsampleNeck
# -> MaskQueryBEVHead (100 queries, 4 layers). +-5.12 m at the seed's 2 cm = 512 x 512 cells. z range in the
# LiDAR frame: the floor (sensor 0.45 m up) and the ceiling are left out, so clusters hold objects only.
# abs_pos (ours): the sensor sits at the grid centre, and windows with a relative bias alone cannot tell which
# side of a scanned wall face looks away from it (tiny demo AP50 0.266 -> 0.326, PQ 0.193 -> 0.260;
# docs/experiments/indoorbev_r6_absolute_position.md).
# merge_rounds (ours): Mask2Former's merge drops two duplicates that split an object both; in rounds the better one
# stays (tiny demo, seed 1: PQ 0.367 -> 0.398, 220 held-out scans 0.427 -> 0.452;
# docs/experiments/indoorbev_r13_merge_rounds.md).
# min_piece_area (ours, m^2): a segment whose cells fall apart is one object per 8-connected piece, pieces under
# 0.05 m^2 (20 cells at 5 cm) dropped: one query often paints several chairs (tiny demo, seed 1: PQ 0.398 -> 0.530,
# AP50 0.550 -> 0.651; 220 held-out scans PQ 0.452 -> 0.548; docs/experiments/indoorbev_r14_mask_pieces.md).
# Model only: the data (configs/_base_/datasets/indoorbev_synthetic.py) and schedule come from the experiment configs.
from bevstack.config import ref

pc_range = (-5.12, -5.12, -0.35, 5.12, 5.12, 2.0)
num_classes = 9  # wall, door, table, chair, shelf, cabinet, person, robot, misc

model = dict(
    type='LidarMaskBEVDetector',
    point_encoder=dict(type='AxisFusionPCCN', point_cloud_range=ref('pc_range'), voxel_size=(0.02, 0.02), z_bins=8,
                       hidden=64, out_channels=64),
    backbone=dict(type='SwinBEVBackbone', in_channels=64, embed_dim=96, depths=(2, 2, 6, 2), heads=(3, 6, 12, 24),
                  window=8, mlp_ratio=4.0, drop_path_rate=0.2, with_cp=False, abs_pos=True),
    neck=dict(type='BEVUpsampleNeck', in_channels=(96, 192, 384, 768), out_channels=256),
    head=dict(type='MaskQueryBEVHead', num_classes=ref('num_classes'), in_channels=256, num_queries=100, num_layers=4,
              heads=8, self_attn='standard', cls_weight=2.0, mask_weight=5.0, dice_weight=5.0, reg_weight=5.0,
              no_object_weight=0.1, score_threshold=0.5, overlap_threshold=0.8, merge_rounds=3,
              min_piece_area=0.05, point_cloud_range=ref('pc_range')))
