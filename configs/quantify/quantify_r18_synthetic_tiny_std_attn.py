# Table IV ablation twin of quantify_r18_synthetic_tiny.py: standard softmax self-attention in the BEV
# encoder instead of Quantify attention (the demo's dense CenterDetHead has no attention); nothing else
# changes.
_base_ = ['./quantify_r18_synthetic_tiny.py']

model = dict(bev_encoder=dict(self_attn=dict(type='MultiheadAttention')))
