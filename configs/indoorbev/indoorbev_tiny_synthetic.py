# The tiny IndoorBEV model of issue 26: +-3.2 m at 5 cm (128 x 128 cells), depths (2, 2, 2, 2), dim 32, 20 queries,
# on the indoor world with true footprint polygons; a short schedule for 2 CPU cores (tools/demo.py --task indoorbev).
from bevstack.config import ref

_base_ = ['../_base_/models/indoorbev_swin.py', '../_base_/datasets/indoorbev_synthetic.py',
          '../_base_/schedules/indoorbev_adamw_cosine.py', '../_base_/default_runtime.py']

pc_range = (-3.2, -3.2, -0.35, 3.2, 3.2, 2.0)

model = dict(
    point_encoder=dict(voxel_size=(0.05, 0.05), z_bins=8, hidden=32, out_channels=32),
    backbone=dict(in_channels=32, embed_dim=32, depths=(2, 2, 2, 2), heads=(1, 2, 4, 8), drop_path_rate=0.1),
    # FPN's 3 x 3 output conv: masks that keep their boundaries (two seeds, 220 held-out scans: AP50 / PQ 0.464 /
    # 0.372 -> 0.496 / 0.412; step +6 %; docs/experiments/indoorbev_r10_output_conv.md)
    neck=dict(in_channels=(32, 64, 128, 256), out_channels=64, output_conv=True),
    head=dict(in_channels=64, num_queries=20, heads=4))

# 2 x 2 sub-cell centres decide a 5 cm cell: a 4 cm door leaf stays one line, not 5-12 dashes the model never
# learned (demo AP50 / PQ 0.326 / 0.260 -> 0.379 / 0.285, doors 0 -> 0.52; docs/experiments/indoorbev_r7_thin_parts.md)
footprint_supersample = 2
data = dict(samples_per_gpu=2)
optimizer = dict(lr=1e-3)  # beat 5e-4 on the demo world and a held-out one (docs/experiments/indoorbev_r2_query_init_and_lr.md)
lr_config = dict(warmup_iters=50)
# 30 epochs (1200 iterations) beat 24 with both seeds on the held-out world
# (docs/experiments/indoorbev_r7_thin_parts.md)
runner = dict(max_epochs=30)
val_interval = ref('runner.max_epochs')  # one evaluation, after the last epoch
checkpoint_config = dict(interval=ref('runner.max_epochs'), iter_interval=0)
