# The demo's short schedule (2 CPU cores, ~15 min of training on the default synthetic world:
# 240 train samples, ~1.1 s per iteration of 2 samples with the bf16 backbone): a higher lr with a
# short warm-up, evaluation every 3 epochs and after the last (docs/training.md, docs/benchmarks_engine.md).
optimizer = dict(
    type='AdamW', lr=1e-3, weight_decay=0.01,
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
lr_config = dict(policy='cosine', warmup_iters=50, warmup_ratio=0.1, min_lr_ratio=0.05)
grad_clip = dict(max_norm=35, norm_type=2)
accumulate_steps = 1
runner = dict(max_epochs=7)
val_interval = 3  # evaluate every 3 epochs (and after the last)
