# The tiny IndoorBEV model of issue 26: +-3.2 m at 5 cm (128 x 128 cells), depths (2, 2, 2, 2), dim 32, 20 queries.
# Model only, like its base: the dataset, pipeline and schedule sections are not built yet (docs/indoorbev.md).
from bevstack.config import ref

_base_ = ['../_base_/models/indoorbev_swin.py']

pc_range = (-3.2, -3.2, -0.35, 3.2, 3.2, 2.0)

model = dict(
    point_encoder=dict(voxel_size=(0.05, 0.05), z_bins=8, hidden=32, out_channels=32),
    backbone=dict(in_channels=32, embed_dim=32, depths=(2, 2, 2, 2), heads=(1, 2, 4, 8), drop_path_rate=0.1),
    neck=dict(in_channels=(32, 64, 128, 256), out_channels=64),
    head=dict(in_channels=64, num_queries=20, heads=4))
