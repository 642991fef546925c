"""Multi-scale deformable sampling equals a brute-force per-point bilinear reference."""
import torch

from bevstack.models.attention.deformable import ms_deform_sample, ms_deform_sample_reference


def test_ms_deform_sample_matches_bruteforce():
    torch.manual_seed(0)
    b, q, m, d, p = 2, 5, 2, 3, 3
    shapes = [(6, 8), (3, 4)]
    values = [torch.randn(b, m, d, h, w, dtype=torch.float64) for h, w in shapes]
    # include points outside the map (zero padding) and on borders
    locs = torch.rand(b, q, m, len(shapes), p, 2, dtype=torch.float64) * 1.4 - 0.2
    weights = torch.rand(b, q, m, len(shapes), p, dtype=torch.float64)
    out = ms_deform_sample(values, locs, weights)
    assert out.shape == (b, q, m * d)
    torch.testing.assert_close(out, ms_deform_sample_reference(values, locs, weights))


def test_sample_at_pixel_centre_reads_that_pixel():
    value = torch.arange(12, dtype=torch.float32).view(1, 1, 1, 3, 4)  # (B, M, D, H, W)
    locs = torch.tensor([(2 + 0.5) / 4, (1 + 0.5) / 3]).view(1, 1, 1, 1, 1, 2)
    out = ms_deform_sample([value], locs, torch.ones(1, 1, 1, 1, 1))
    assert out.item() == value[0, 0, 0, 1, 2].item()
