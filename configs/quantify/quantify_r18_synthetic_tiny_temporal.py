# The demo-size model (quantify_r18_synthetic_tiny.py) with 2 s of history (docs/temporal.md): the current
# BEV attends over the 4 previous key frames' BEVs warped into the current ego frame (BEVFormer-style
# temporal self-attention), the detection head regresses velocity from the fused BEV and the motion
# head runs its GRU over the observed steps before the future cascade.  Training reads clips
# (ClipDataset: key frame + up to 4 previous key frames of its scene, same augmentation); val/test
# stream the scenes in order and keep the previous BEVs in a cache (one backbone pass per frame).
# Swap the fusion for the aligned-concat + conv baseline: --cfg-options model.bev_encoder.fusion.type=ConcatConvFusion
# (model.bev_encoder.motion=None drops the motion cost volume)
from bevstack.config import ref

_base_ = ['./quantify_r18_synthetic_tiny.py']


model = dict(
    type='TemporalMultiTaskBEVDetector',
    history_grad=False,  # history BEVs are recomputed without gradients (as BEVFormer's prev_bev)
    # when streaming, vehicle velocities and tracks from the previous frames' detections (sub-cell centres
    # over 2 s) that the motion head extrapolates and observes: the BEV features alone do not show a car
    # move (docs/temporal.md)
    history_velocity=dict(type='HistoryVelocity'),
    bev_encoder=dict(
        _delete_=True, type='TemporalBEVEncoder', num_history=4, history_seconds=2.0,
        spatial=ref('_base_.model.bev_encoder'),  # the single-frame encoder of the base config
        fusion=dict(type='TemporalSelfAttention'),  # defaults: 4 heads x 1 point per frame, 32-ch values
        # a cost volume of the newest frame pair (+-6 cells every 3): states the motion the
        # velocity regression needs instead of leaving it to learned offsets
        motion=dict(type='BEVMotionCorrelation', max_disp=6, stride=3)),
    heads=dict(
        # box velocity = the cost volume's flow (cells per 0.5 s -> m/s, supervised with the GT
        # velocity: loss_flow) + the regressed residual
        det=dict(velocity_from_flow=True, flow_seconds=0.5),
        # the GRU over the 4 observed steps (GT past in training, the tracked past at test), 3 of 6 modes
        # on the box velocity's extrapolation and 3 free of it (docs/temporal.md)
        motion=dict(type='TemporalGRUMotionHead', past_steps=4, step_seconds=0.5)),
)

data = dict(train=dict(type='ClipDataset', num_history=4, history_seconds=2.0))
