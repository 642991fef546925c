# IndoorBEV schedule (issue 26): AdamW as Mask2Former (lr 1e-4, weight decay 0.05; no 0.1x backbone: ours is
# trained from scratch), cosine with a linear warm-up, gradient clipping (ours), 50 epochs.
optimizer = dict(type='AdamW', lr=1e-4, weight_decay=0.05)
lr_config = dict(policy='cosine', warmup_iters=500, warmup_ratio=0.1, min_lr_ratio=1e-2)
grad_clip = dict(max_norm=1.0, norm_type=2)
accumulate_steps = 1
runner = dict(max_epochs=50, max_iters=None)  # max_iters: a cap for smoke runs
val_interval = 5
