"""bevstack.datasets (see docs/architecture.md and docs/datasets.md): info cache,
``NuScenesDataset``, transforms and collate.  The synthetic world lives in ``.synthetic``."""
from . import clips, transforms
from .collate import collate
from .errors import DataError, SampleLoadError
from .info_cache import InfoCacheMismatch, create_info_cache, load_info_cache
from .nuscenes_dataset import NuScenesDataset
from .robot_dataset import RobotBEVDataset
from .offroad_seg import OffroadSegDataset, label_counts
from .indoor_dataset import IndoorBEVDataset, lidar_collate

__all__ = ['clips', 'transforms', 'collate', 'DataError', 'SampleLoadError', 'InfoCacheMismatch',
           'create_info_cache', 'load_info_cache', 'NuScenesDataset', 'RobotBEVDataset',
           'OffroadSegDataset', 'label_counts', 'IndoorBEVDataset', 'lidar_collate']
