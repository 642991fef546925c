# Paper-scale schedule: AdamW, backbone at 0.1x lr, cosine with a 500-iteration linear warm-up,
# gradient clipping at 35, 24 epochs (docs/training.md describes every key).
optimizer = dict(
    type='AdamW', lr=2e-4, weight_decay=0.01,
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
lr_config = dict(policy='cosine', warmup_iters=500, warmup_ratio=1.0 / 3, min_lr_ratio=1e-3)
grad_clip = dict(max_norm=35, norm_type=2)
accumulate_steps = 1
runner = dict(max_epochs=24, max_iters=None)  # max_iters: a cap for smoke runs (None: the epochs decide)
val_interval = 1
