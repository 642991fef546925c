"""Detectors (DETECTORS registry): the multi-task BEV model and the coarse/fine semantic-elevation model."""
from .coarse_fine_bev import CoarseFineBEVDetector
from .multitask_bev import MultiTaskBEVDetector
from .lidar_mask_bev import LidarMaskBEVDetector
