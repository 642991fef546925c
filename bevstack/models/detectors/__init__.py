"""Detectors (DETECTORS registry): the multi-task BEV model."""
from .multitask_bev import MultiTaskBEVDetector
from .lidar_mask_bev import LidarMaskBEVDetector
