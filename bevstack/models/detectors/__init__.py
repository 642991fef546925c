"""Detectors (DETECTORS registry): the multi-task BEV model, the coarse/fine semantic-elevation model,
the image segmentor and the LiDAR mask-query model."""
from .coarse_fine_bev import CoarseFineBEVDetector
from .image_segmentor import ImageSegmentor
from .multitask_bev import MultiTaskBEVDetector
from .lidar_mask_bev import LidarMaskBEVDetector
