"""Detectors (DETECTORS registry): the multi-task BEV model and the image segmentor."""
from .image_segmentor import ImageSegmentor
from .multitask_bev import MultiTaskBEVDetector
