"""Small helpers shared by model components (positional encodings, pretrained loading, FLOP rules,
the detection box code and Hungarian matching)."""
from . import flop_formulas  # noqa: F401  (registers FLOP rules for CPU attention kernels)
from .box_coder import CODE_SIZE, decode_boxes, denormalize_centers, encode_boxes, normalize_centers
from .hungarian import HungarianAssigner3D, hungarian_match
from .mask_matcher import MaskHungarianMatcher
from .positional_encoding import LearnedPositionalEncoding2D, SinePositionalEncoding2D
from .pretrained import load_pretrained

__all__ = ['LearnedPositionalEncoding2D', 'SinePositionalEncoding2D', 'load_pretrained', 'CODE_SIZE',
           'decode_boxes', 'encode_boxes', 'normalize_centers', 'denormalize_centers',
           'HungarianAssigner3D', 'hungarian_match', 'MaskHungarianMatcher']
