"""SwinBEVBackbone: masked cyclic-shift SW-MSA equals naive shifted windows; bias index range; with_cp."""
import torch

from bevstack.models.backbones.swin_blocks import SwinBlock, relative_position_index
from bevstack.registry import BACKBONES


def _naive_shifted_windows(attn, x, window, shift):
    """Attention inside the windows of the partition shifted by `shift` (partial windows at the
    borders, no wrap-around), with the same relative position bias, on a padded (B, H, W, C) map."""
    b, h, w, c = x.shape
    heads, hd = attn.heads, c // attn.heads
    rows, cols = torch.meshgrid(torch.arange(h), torch.arange(w), indexing='ij')
    group = ((rows + window - shift) // window) * 1000 + (cols + window - shift) // window
    out = torch.zeros_like(x)
    for g in group.unique():
        ys, xs = (group == g).nonzero(as_tuple=True)
        tokens = x[:, ys, xs]                                          # (B, n, C)
        q, k, v = attn.qkv(tokens).view(b, -1, 3, heads, hd).permute(2, 0, 3, 1, 4)
        dy, dx = ys[:, None] - ys[None], xs[:, None] - xs[None]
        bias = attn.bias_table[(dy + window - 1) * (2 * window - 1) + dx + window - 1].permute(2, 0, 1)
        a = ((q * attn.scale) @ k.transpose(-2, -1) + bias).softmax(-1) @ v
        out[:, ys, xs] = attn.proj(a.transpose(1, 2).reshape(b, -1, c))
    return out


def test_masked_cyclic_shift_equals_naive_shifted_windows():
    torch.manual_seed(0)
    for window, shift, size in ((4, 2, (12, 16)), (8, 4, (16, 24)), (4, 2, (8, 8))):
        block = SwinBlock(12, 3, window=window, shift=shift).eval()
        with torch.no_grad():
            block.attn.bias_table.normal_()
            x = torch.randn(2, *size, 12)
            torch.testing.assert_close(block.window_attention(x), _naive_shifted_windows(block.attn, x, window, shift),
                                       atol=1e-5, rtol=1e-5)
            plain = SwinBlock(12, 3, window=window, shift=0).eval()
            plain.load_state_dict(block.state_dict())
            torch.testing.assert_close(plain.window_attention(x), _naive_shifted_windows(block.attn, x, window, 0),
                                       atol=1e-5, rtol=1e-5)


def test_bias_index_covers_the_table_and_stays_in_range():
    for m in (2, 7, 8):
        idx = relative_position_index(m)
        assert idx.shape == (m * m, m * m) and idx.min() == 0 and idx.max() == (2 * m - 1) ** 2 - 1
        assert len(idx.unique()) == (2 * m - 1) ** 2 and (idx.diagonal() == (m - 1) * (2 * m - 1) + m - 1).all()


def _backbone(with_cp):
    torch.manual_seed(1)
    return BACKBONES.build(dict(type='SwinBEVBackbone', in_channels=5, embed_dim=8, depths=(2, 2, 2, 2),
                                heads=(1, 2, 2, 4), window=4, drop_path_rate=0.0, with_cp=with_cp))


def test_strides_shapes_and_with_cp_equal_outputs_and_gradients():
    x = torch.randn(2, 5, 30, 21)
    plain, cp = _backbone(False).train(), _backbone(True).train()
    outs = plain(x)
    assert [tuple(o.shape) for o in outs] == [(2, 8, 30, 21), (2, 16, 15, 11), (2, 32, 8, 6), (2, 64, 4, 3)]
    outs_cp = cp(x.clone().requires_grad_(True))
    for a, b in zip(outs, outs_cp):
        torch.testing.assert_close(a, b)
    sum(o.square().mean() for o in outs).backward()
    sum(o.square().mean() for o in outs_cp).backward()
    for (name, p), q in zip(plain.named_parameters(), cp.parameters()):
        torch.testing.assert_close(p.grad, q.grad, msg=name)


def test_abs_pos_tells_the_grid_centre_from_its_edge():
    # without abs_pos two identical 1-cell blobs in different places give the same local output (window
    # equivariance); with it they differ, and the encoding is the DETR sine of the cell's place in the grid
    torch.manual_seed(0)
    x = torch.zeros(1, 4, 16, 16)
    x[0, :, 4, 4] = x[0, :, 12, 12] = 1.0
    for abs_pos in (False, True):
        net = BACKBONES.build(dict(type='SwinBEVBackbone', in_channels=4, embed_dim=8, depths=(2,), heads=(2,),
                                   window=4, drop_path_rate=0.0, abs_pos=abs_pos)).eval()
        with torch.no_grad():
            out = net(x)[0]
        same = torch.allclose(out[0, :, 4:6, 4:6], out[0, :, 12:14, 12:14], atol=1e-5)
        assert same != abs_pos
