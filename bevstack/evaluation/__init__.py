"""bevstack.evaluation: nuScenes detection (devkit-equal, vectorised), map IoU, motion, semantic."""
from .metric import NuScenesDetectionMetric

__all__ = ['NuScenesDetectionMetric']
