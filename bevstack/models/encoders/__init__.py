"""BEV encoders (ENCODERS registry)."""
from .axis_fusion_pccn import AxisFusionPCCN
from .quantify_bev_encoder import BEVEncoderLayer, QuantifyBEVEncoder, pillar_reference_points

__all__ = ['AxisFusionPCCN', 'QuantifyBEVEncoder', 'BEVEncoderLayer', 'pillar_reference_points']
