# NVlabs/SegFormer's schedule: AdamW lr 6e-5, wd 0.01, decode head lr x10, poly (power 1),
# 1500 linear warm-up iterations, 160k iterations (the runner counts epochs; max_iters caps them).
optimizer = dict(type='AdamW', lr=6e-5, betas=(0.9, 0.999), weight_decay=0.01,
                 paramwise_cfg=dict(custom_keys={'decode_head': dict(lr_mult=10.0)}))
lr_config = dict(policy='poly', power=1.0, min_lr_ratio=0.0, warmup_iters=1500, warmup_ratio=1e-6)
grad_clip = None
accumulate_steps = 1
runner = dict(max_epochs=2000, max_iters=160000)
val_interval = 200
