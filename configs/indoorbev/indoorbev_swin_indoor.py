# IndoorBEV at the seed's resolution (issue 26): +-5.12 m at 2 cm = 512 x 512 cells, Swin-T-like backbone,
# 100 queries; the indoor world (configs/_base_/datasets/indoorbev_synthetic.py), AdamW, cosine + warm-up.
_base_ = ['../_base_/models/indoorbev_swin.py', '../_base_/datasets/indoorbev_synthetic.py',
          '../_base_/schedules/indoorbev_adamw_cosine.py', '../_base_/default_runtime.py']

data = dict(samples_per_gpu=2)
