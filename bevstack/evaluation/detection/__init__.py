"""nuScenes detection protocol (detection_cvpr_2019), vectorised and equal to the devkit."""
from .boxes import DetBoxes, RackBoxes
from .core import DetectionResult, evaluate_detection
from .filters import filter_mask
from .protocol import DetectionProtocol

__all__ = ['DetBoxes', 'RackBoxes', 'DetectionResult', 'evaluate_detection', 'filter_mask',
           'DetectionProtocol']
