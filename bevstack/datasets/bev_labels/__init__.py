"""BEV semantic + elevation labels from depth, semantic images and poses (issue 24 section 2)."""
from .backproject import ClassMap, backproject
from .columns import ground_layers, mode_filter
from .config import LabelConfig
from .generate import LABEL_DIR, frame_labels, generate_bev_labels
from .median import cached_median_elevation, median_elevation
from .voxels import VoxelAccumulator

__all__ = ['ClassMap', 'LABEL_DIR', 'LabelConfig', 'VoxelAccumulator', 'backproject', 'cached_median_elevation',
           'frame_labels', 'generate_bev_labels', 'ground_layers', 'median_elevation', 'mode_filter']
