# The paper setting (quantify_r50_nuscenes.py) with 2 s of history, as the paper's prediction head reads
# "the last 2 seconds" (Sec. III-E, IV-A): 4 previous key frames at 2 Hz, temporal self-attention over
# the ego-aligned previous BEVs, GRU over the observed steps.  docs/temporal.md.  (The fusion sets num_heads,
# so swapping it for ConcatConvFusion needs a config file with fusion=dict(_delete_=True, type='ConcatConvFusion').)
from bevstack.config import ref

_base_ = ['./quantify_r50_nuscenes.py']


model = dict(
    type='TemporalMultiTaskBEVDetector',
    history_grad=False,
    history_velocity=dict(type='HistoryVelocity'),  # the tracked velocities and past the motion head reads
    bev_encoder=dict(
        _delete_=True, type='TemporalBEVEncoder', num_history=4, history_seconds=2.0,
        spatial=ref('_base_.model.bev_encoder'),  # the single-frame encoder of the base config
        fusion=dict(type='TemporalSelfAttention', num_heads=8, num_points=4, dropout=0.1),
        # 0.512 m cells: +-12 cells covers 12 m/s over the 0.5 s frame gap
        motion=dict(type='BEVMotionCorrelation', corr_dims=32, max_disp=12, stride=3, hidden_dims=64)),
    heads=dict(motion=dict(type='TemporalGRUMotionHead', past_steps=4, step_seconds=0.5)),
)

data = dict(train=dict(type='ClipDataset', num_history=4, history_seconds=2.0))
