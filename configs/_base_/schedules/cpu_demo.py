# The demo's short schedule, sized for 2 CPU cores and the default synthetic world (docs/benchmarks_engine.md
# has its timing): a higher lr with a short warm-up, one evaluation at the end (docs/training.md).
optimizer = dict(
    type='AdamW', lr=1e-3, weight_decay=0.01,
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
lr_config = dict(policy='cosine', warmup_iters=50, warmup_ratio=0.1, min_lr_ratio=0.05)
grad_clip = dict(max_norm=35, norm_type=2)
accumulate_steps = 1
# 8 epochs: what fits the demo's time budget with the bf16 convs and 2 cross-attention points; more
# iterations are the surest gain here (docs/benchmarks_engine.md). max_iters: a cap for smoke runs.
runner = dict(max_epochs=8, max_iters=None)
val_interval = 8  # evaluate after the last iteration only: each evaluation takes time from the budget
