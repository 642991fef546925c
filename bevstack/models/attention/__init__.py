"""Attention modules (ATTENTION registry): standard, Quantify, spatial cross-attention."""
from .deformable import ms_deform_sample
from .multihead import MultiheadAttention
from .quantify import QuantifyAttention, attention_flops
from .spatial_cross import SpatialCrossAttention, project_reference_points

__all__ = ['MultiheadAttention', 'QuantifyAttention', 'SpatialCrossAttention', 'ms_deform_sample',
           'project_reference_points', 'attention_flops']
