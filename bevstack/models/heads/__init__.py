"""Task heads over BEV features (HEADS registry): detection, map segmentation, motion,
semantic and elevation BEV."""
from .. import losses  # noqa: F401  (the heads build their default losses by name)
from .decoder import BEVDeformableCrossAttention, QueryDecoderLayer
from .center_det_head import CenterDetHead
from .det_head import QuantifyDetHead
from .heatmap_query_init import HeatmapQueryInit
from .gru_motion_head import GRUMotionHead
from .map_seg_head import BEVMapSegHead
from .semantic_bev_head import SemanticBEVHead
from .elevation_bin_head import ElevationBinHead
from .mask_query_bev_head import MaskQueryBEVHead
from .segformer_head import SegFormerHead
