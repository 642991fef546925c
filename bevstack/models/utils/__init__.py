"""Small helpers shared by model components (positional encodings, pretrained loading, FLOP rules)."""
from . import flop_formulas  # noqa: F401  (registers FLOP rules for CPU attention kernels)
from .positional_encoding import LearnedPositionalEncoding2D, SinePositionalEncoding2D
from .pretrained import load_pretrained

__all__ = ['LearnedPositionalEncoding2D', 'SinePositionalEncoding2D', 'load_pretrained']
