"""Temporal BEV (docs/temporal.md): ego-motion alignment, fusion, the temporal encoder/detector,
the motion head over observed steps and streaming inference helpers."""
from . import bev_warp, fusion, history_velocity, motion_correlation, temporal_detector, temporal_encoder  # noqa: F401
from . import temporal_gru_motion_head  # noqa: F401
from .bev_warp import relative_pose, warp_bev
from .fusion import ConcatConvFusion, TemporalSelfAttention
from .history_velocity import HistoryVelocity
from .motion_correlation import BEVMotionCorrelation
from .temporal_detector import TemporalMultiTaskBEVDetector
from .temporal_encoder import TemporalBEVEncoder, history_window_us
from .mode_prior import ModePrior
from .observed_past import GTPast, TrackedPast
from .temporal_gru_motion_head import ObservedSteps, TemporalGRUMotionHead
