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
    # when streaming, vehicle velocities from the previous frames' detections (sub-cell centres over
    # 2 s), before the motion head extrapolates them: the BEV features alone do not show a car move
    # (docs/benchmarks_temporal.md); also its best runner-up hypothesis per box (alternative_priors)
    history_velocity=dict(type='HistoryVelocity', alternatives=1),
    bev_encoder=dict(
        _delete_=True, type='TemporalBEVEncoder', num_history=4, history_seconds=2.0,
        spatial=ref('_base_.model.bev_encoder'),  # the single-frame encoder of the base config
        fusion=dict(type='TemporalSelfAttention'),  # defaults: 4 heads x 1 point per frame, 32-ch values
        # a cost volume of the newest frame pair (+-6 cells every 3): states the motion the
        # velocity regression needs instead of leaving it to learned offsets
        motion=dict(type='BEVMotionCorrelation', max_disp=6, stride=3)),
    # the motion head observes each past step's position (trained on the GT past, jittered and thinned
    # like tracked detections; at test the tracker's matched past centres, else the velocity backtrack)
    # and extrapolates the box velocity
    heads=dict(
        # box velocity = the cost volume's flow (cells per 0.5 s -> m/s, supervised with the GT
        # velocity: loss_flow) + the regressed residual
        det=dict(velocity_from_flow=True, flow_seconds=0.5),
        motion=dict(type='TemporalGRUMotionHead', past_steps=4, step_seconds=0.5,
                    train_past='gt', past_noise=0.3, past_drop=0.1, velocity_prior=True,
                    # 3 of the 6 modes extrapolate the box velocity, 3 are free of it: a wrong tracked
                    # velocity does not shift every mode
                    free_modes=3,
                    # ... and observe the history where the agent is now, not the track: a lost track
                    # (a far mover held as standing still) steers none of these 3
                    free_past='here',
                    # at test, a box the tracker holds still gets its best moving runner-up on the 3
                    # prior modes (the free ones cover standing still): a far mover's lost track
                    alternative_priors=True,
                    # the prior modes train on the GT velocity (the tracked boxes' velocities at test):
                    # they learn the deviation from it, not to make up for the head's ~0 on movers
                    gt_velocity_prob=1.0)),
)

data = dict(train=dict(type='ClipDataset', num_history=4, history_seconds=2.0))
