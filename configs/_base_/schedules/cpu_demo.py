# The demo's short schedule, sized for 2 CPU cores and the default synthetic world (docs/benchmarks_engine.md
# has its timing): a higher lr with a short warm-up, one evaluation at the end (docs/training.md).
# One lr for every part: the tiny models train their backbone from scratch, where the 0.1x backbone lr of
# fine-tuning recipes only slows learning (6 epochs at 1x beat 8 at 0.1x by 0.03 mAP: docs/benchmarks_engine.md).
optimizer = dict(type='AdamW', lr=1e-3, weight_decay=0.01)
lr_config = dict(policy='cosine', warmup_iters=50, warmup_ratio=0.1, min_lr_ratio=0.05)
grad_clip = dict(max_norm=35, norm_type=2)
accumulate_steps = 1
# 8 epochs of a demo-size world; a config whose budget is tighter sets fewer. max_iters: a cap for smoke runs.
runner = dict(max_epochs=8, max_iters=None)
val_interval = 8  # evaluate after the last iteration only: each evaluation takes time from the budget
