"""bevstack.evaluation: nuScenes detection (devkit-equal, vectorised), map IoU, motion, semantic."""
from .map_seg import BEVMapSegMetric
from .metric import NuScenesDetectionMetric
from .motion import MotionMetric
from .semantic import BEVSemanticMetric

__all__ = ['NuScenesDetectionMetric', 'BEVMapSegMetric', 'MotionMetric', 'BEVSemanticMetric']
