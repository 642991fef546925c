"""BEV encoders (ENCODERS registry)."""
from .axis_fusion_pccn import AxisFusionPCCN
from .coarse_fine_sampler import CoarseFineSampler
from .quantify_bev_encoder import BEVEncoderLayer, QuantifyBEVEncoder, pillar_reference_points
from .sparse_feature_pulling import SparseFeaturePulling

__all__ = ['AxisFusionPCCN', 'CoarseFineSampler', 'SparseFeaturePulling', 'QuantifyBEVEncoder', 'BEVEncoderLayer',
           'pillar_reference_points']
