"""bevstack.evaluation: nuScenes detection (devkit-equal, vectorised), map IoU, motion, semantic."""
from .drivable import DrivableSegMetric
from .map_seg import BEVMapSegMetric
from .metric import NuScenesDetectionMetric
from .motion import MotionMetric
from .semantic import BEVSemanticMetric

__all__ = ['NuScenesDetectionMetric', 'BEVMapSegMetric', 'MotionMetric', 'BEVSemanticMetric', 'DrivableSegMetric']
from .leaderboard import format_leaderboard  # noqa: E402
from .predictions_io import PredictionRecorder, load_predictions, save_predictions  # noqa: E402

__all__ += ['format_leaderboard', 'PredictionRecorder', 'load_predictions', 'save_predictions']
