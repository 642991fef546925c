"""BEV encoders (ENCODERS registry)."""
from .quantify_bev_encoder import BEVEncoderLayer, QuantifyBEVEncoder, pillar_reference_points

__all__ = ['QuantifyBEVEncoder', 'BEVEncoderLayer', 'pillar_reference_points']
