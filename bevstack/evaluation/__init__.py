"""bevstack.evaluation: nuScenes detection (devkit-equal, vectorised), map IoU, motion, semantic."""
from .bev_mask import BEVMaskMetric
from .drivable import DrivableSegMetric
from .map_seg import BEVMapSegMetric
from .metric import NuScenesDetectionMetric
from .motion import MotionMetric
from .semantic import BEVSemanticMetric
from .semelev_metric import SemanticElevationMetric

__all__ = ['BEVMaskMetric', 'NuScenesDetectionMetric', 'BEVMapSegMetric', 'MotionMetric', 'BEVSemanticMetric',
           'SemanticElevationMetric', 'DrivableSegMetric']
from .leaderboard import format_leaderboard  # noqa: E402
from .predictions_io import PredictionRecorder, load_predictions, save_predictions  # noqa: E402

__all__ += ['format_leaderboard', 'PredictionRecorder', 'load_predictions', 'save_predictions']
