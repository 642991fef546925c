# The demo's short schedule (2 CPU cores, ~15 min of training on the default synthetic world:
# 240 train samples, ~1.0 s per iteration of 2 samples with the bf16 backbone and head): a higher lr with a
# short warm-up, one evaluation at the end (docs/training.md, docs/benchmarks_engine.md).
optimizer = dict(
    type='AdamW', lr=1e-3, weight_decay=0.01,
    paramwise_cfg=dict(custom_keys={'img_backbone': dict(lr_mult=0.1)}))
lr_config = dict(policy='cosine', warmup_iters=50, warmup_ratio=0.1, min_lr_ratio=0.05)
grad_clip = dict(max_norm=35, norm_type=2)
accumulate_steps = 1
# 8 epochs (960 iterations): what fits the demo's 20 minutes with the bf16 convs and 2 cross-attention
# points; more iterations are the surest gain here (9 epochs: mAP 0.231, docs/benchmarks_engine.md)
runner = dict(max_epochs=8)
val_interval = 8  # evaluate after the last iteration only (each evaluation costs ~12 s of the budget)
