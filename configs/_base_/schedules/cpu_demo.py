# The demo's short schedule (2 CPU cores, minutes): a higher lr with a short warm-up, and
# evaluation only at the end (docs/training.md).
optimizer = dict(
    type='AdamW', lr=1e-3, weight_decay=0.01,
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
lr_config = dict(policy='cosine', warmup_iters=20, warmup_ratio=0.1, min_lr_ratio=0.05)
grad_clip = dict(max_norm=35, norm_type=2)
accumulate_steps = 1
runner = dict(max_epochs=12)
evaluation = dict(interval=12)
checkpoint_config = dict(interval=4, iter_interval=50)
log_config = dict(interval=10)
