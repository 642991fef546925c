# The dense twin of pointbev_semelev_r18_synthetic_tiny.py (every cell in training too, the UNet and heads
# dense): the reference of `tools/benchmark.py CONFIG --compare CONFIG_DENSE` (issue 24 section 6).
_base_ = ['./pointbev_semelev_r18_synthetic_tiny.py']

model = dict(sampler=dict(coarse_mode='dense'))
