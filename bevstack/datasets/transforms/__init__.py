"""Registered transforms of the dataset pipeline (one concern per file, see docs/datasets.md)."""
from .compose import Compose
from .loading import LoadMultiViewImages
from .image_aug import NormalizeImages, PhotometricDistortion, ResizeCropFlipImage
from .bev_aug import GlobalRotScaleFlipBEV
from .filters import ObjectClassFilter, ObjectRangeFilter, ObjectValidFilter, select_objects
from .map_raster import LocationGeometry, MapRasterizer
from .motion_targets import MotionTargets
from .formatting import FormatSample
from .points_depth import PointsToDepth
from .bev_labels import FormatSemElev, LoadBEVLabels, RotateFlipBEVLabels
from .lidar_bev import LidarBEVMask

__all__ = ['Compose', 'LoadMultiViewImages', 'NormalizeImages', 'PhotometricDistortion',
           'ResizeCropFlipImage', 'GlobalRotScaleFlipBEV', 'ObjectClassFilter',
           'ObjectRangeFilter', 'ObjectValidFilter', 'select_objects', 'MapRasterizer',
           'LocationGeometry', 'MotionTargets', 'FormatSample', 'PointsToDepth', 'FormatSemElev', 'LoadBEVLabels',
           'RotateFlipBEVLabels', 'LidarBEVMask']
from .drivable import FormatSegSample, LoadDrivableSample, SegRandomFlip, SegResize  # noqa: E402

__all__ += ['LoadDrivableSample', 'SegResize', 'SegRandomFlip', 'FormatSegSample']
from .lidar_loading import LoadFootprints, LoadLidarPoints, PointsRangeFilter  # noqa: E402
from .lidar_aug import ObjectPerturb, PointJitter, RangeDropout  # noqa: E402
from .footprint_raster import RasterizeFootprints  # noqa: E402
from .lidar_format import FormatLidarSample  # noqa: E402
from .object_insert import ObjectInsert  # noqa: E402

__all__ += ['LoadLidarPoints', 'LoadFootprints', 'PointsRangeFilter', 'RangeDropout', 'PointJitter', 'ObjectPerturb',
            'RasterizeFootprints', 'FormatLidarSample', 'ObjectInsert']
