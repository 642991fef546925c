# Table IV ablation twin of quantify_r50_nuscenes.py: standard softmax attention instead of Quantify
# attention in the BEV encoder's and the detection decoder's self-attention; nothing else changes.
_base_ = ['./quantify_r50_nuscenes.py']

model = dict(bev_encoder=dict(self_attn=dict(type='MultiheadAttention')),
             heads=dict(det=dict(self_attn=dict(type='MultiheadAttention'))))
