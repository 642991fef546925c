"""SinePositionalEncoding2D: DETR's sines of the normalised row / column, the last map kept for reuse."""
import math

import torch

from bevstack.models.utils import SinePositionalEncoding2D


def test_sine_map_values_and_the_kept_map():
    enc = SinePositionalEncoding2D(4)
    pos = enc(3, 5)
    assert pos.shape == (1, 8, 3, 5)
    row = (1 + 0.5) / 3 * 2 * math.pi  # row 1, first frequency (temperature ** 0)
    assert math.isclose(float(pos[0, 0, 1, 2]), math.sin(row), abs_tol=1e-6)
    assert math.isclose(float(pos[0, 1, 1, 2]), math.cos(row), abs_tol=1e-6)
    col = (4 + 0.5) / 5 * 2 * math.pi
    assert math.isclose(float(pos[0, 4, 0, 4]), math.sin(col), abs_tol=1e-6)
    assert enc(3, 5) is pos  # the same size reuses the map
    other = enc(6, 5)
    assert other.shape == (1, 8, 6, 5) and torch.equal(SinePositionalEncoding2D(4)(6, 5), other)
    assert torch.equal(enc(3, 5), pos)  # rebuilt after another size, the same values
