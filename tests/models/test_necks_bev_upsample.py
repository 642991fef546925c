"""BEVUpsampleNeck: every stage at full size, summed; the optional 3 x 3 output conv mixes a cell's neighbours."""
import pytest
import torch

import bevstack.models  # noqa: F401  (registers the necks)
from bevstack.registry import NECKS


def _feats():
    g = torch.Generator().manual_seed(0)
    return [torch.randn(1, c, 16 // s, 16 // s, generator=g) for c, s in ((8, 1), (16, 2), (32, 4), (64, 8))]


def _change_near_and_far(neck):
    """|out(x + e) - out(x)| summed over channels, at the 8 neighbours of the perturbed finest cell and far off."""
    feats = _feats()
    with torch.no_grad():
        base = neck(feats)
        feats[0][0, :, 8, 8] += 5.0
        diff = (neck(feats) - base).abs().sum(1)[0]
    near = diff[7:10, 7:10].sum() - diff[8, 8]
    return near / 8, diff[0:4, 0:4].mean()


def test_full_size_sum_of_the_stages():
    neck = NECKS.build(dict(type='BEVUpsampleNeck', in_channels=(8, 16, 32, 64), out_channels=16))
    out = neck(_feats())
    assert out.shape == (1, 16, 16, 16)
    near, far = _change_near_and_far(neck)
    assert near < 2 * far  # a cell's 1 x 1 features reach its neighbours only through the GroupNorm statistics


def test_output_conv_mixes_the_neighbourhood_and_is_non_negative():
    torch.manual_seed(0)
    neck = NECKS.build(dict(type='BEVUpsampleNeck', in_channels=(8, 16, 32, 64), out_channels=16, output_conv=True))
    out = neck(_feats())
    assert out.shape == (1, 16, 16, 16) and out.min() >= 0
    near, far = _change_near_and_far(neck)
    assert near > 10 * far


def test_a_wrong_number_of_stages_names_both_counts():
    neck = NECKS.build(dict(type='BEVUpsampleNeck', in_channels=(8, 16), out_channels=16))
    with pytest.raises(ValueError, match='4 feature maps for 2 in_channels'):
        neck(_feats())
