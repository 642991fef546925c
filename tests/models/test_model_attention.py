"""Standard and Quantify attention: shapes, defaults, gradients, FLOP scaling."""
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

import bevstack.models  # noqa: F401  (registers)
from bevstack.models.attention import attention_flops
from bevstack.registry import ATTENTION

TYPES = ['MultiheadAttention', 'QuantifyAttention']


def _flops(module, *args, **kwargs) -> int:
    with FlopCounterMode(display=False) as counter:
        module(*args, **kwargs)
    return counter.get_total_flops()


@pytest.mark.parametrize('kind', TYPES)
def test_self_and_cross_shapes(kind):
    attn = ATTENTION.build(dict(type=kind, embed_dims=32, num_heads=4))
    q, pos = torch.randn(2, 10, 32), torch.randn(2, 10, 32)
    assert attn(q, query_pos=pos).shape == (2, 10, 32)
    mem = torch.randn(2, 7, 32)
    assert attn(q, mem, mem, query_pos=pos, key_pos=torch.randn(2, 7, 32)).shape == (2, 10, 32)


@pytest.mark.parametrize('kind', TYPES)
def test_default_key_is_query_with_its_pos(kind):
    torch.manual_seed(0)
    attn = ATTENTION.build(dict(type=kind, embed_dims=16, num_heads=2)).eval()
    q, pos = torch.randn(1, 5, 16), torch.randn(1, 5, 16)
    torch.testing.assert_close(attn(q, query_pos=pos), attn(q, q, q, query_pos=pos, key_pos=pos))
    assert not torch.allclose(attn(q, query_pos=pos), attn(q))  # the pos embedding is used


@pytest.mark.parametrize('kind', TYPES)
def test_gradients_reach_every_parameter(kind):
    attn = ATTENTION.build(dict(type=kind, embed_dims=16, num_heads=2))
    q = torch.randn(2, 6, 16, requires_grad=True)
    (attn(q, query_pos=torch.randn(2, 6, 16)) ** 2).sum().backward()
    for name, param in attn.named_parameters():
        assert param.grad is not None and param.grad.abs().sum() > 0, name
    assert q.grad.abs().sum() > 0


def test_quantify_matches_written_out_equations():
    """out_h = K_h softmax(tau_h Q_hat_h^T Q_hat_h)^T per head, then the output projection."""
    torch.manual_seed(1)
    attn = ATTENTION.build(dict(type='QuantifyAttention', embed_dims=8, num_heads=2)).eval()
    with torch.no_grad():
        attn.temperature.copy_(torch.tensor([0.5, 2.0]).view(2, 1, 1))
    x = torch.randn(1, 9, 8)
    q, k = attn.q_proj(x)[0], attn.k_proj(x)[0]  # (N, C)
    heads = []
    for h in range(2):
        qh, kh = q[:, 4 * h:4 * h + 4], k[:, 4 * h:4 * h + 4]
        q_hat = qh / qh.norm(dim=0, keepdim=True)
        corr = torch.softmax(attn.temperature[h, 0, 0] * (q_hat.T @ q_hat), dim=-1)  # (d_h, d_h)
        heads.append(kh @ corr.T)
    expected = attn.out_proj(torch.cat(heads, dim=1))[None]
    torch.testing.assert_close(attn(x), expected)


def test_quantify_rejects_token_mask_and_separate_value():
    attn = ATTENTION.build(dict(type='QuantifyAttention', embed_dims=8, num_heads=2))
    x = torch.randn(1, 4, 8)
    with pytest.raises(NotImplementedError, match='attn_mask'):
        attn(x, attn_mask=torch.ones(4, 4, dtype=torch.bool))
    with pytest.raises(ValueError, match='value'):
        attn(x, x, torch.randn(1, 4, 8))
    with pytest.raises(ValueError, match='value'):
        attn(x, value=torch.randn(1, 4, 8))
    assert attn(x, value=x).shape == (1, 4, 8)  # value = key = query is the self-attention call


def test_quantify_flops_linear_standard_quadratic():
    dims, heads = 64, 8
    quant = ATTENTION.build(dict(type='QuantifyAttention', embed_dims=dims, num_heads=heads))
    std = ATTENTION.build(dict(type='MultiheadAttention', embed_dims=dims, num_heads=heads))
    n = 256
    q1, q2 = torch.randn(1, n, dims), torch.randn(1, 2 * n, dims)
    f_q1, f_q2 = _flops(quant, q1), _flops(quant, q2)
    f_s1, f_s2 = _flops(std, q1), _flops(std, q2)
    assert f_q2 == 2 * f_q1  # exactly linear in the number of tokens
    assert f_s2 > 2.5 * f_s1  # the N^2 terms dominate at N = 4d
    # the analytic formulas of docs/quantify_attention.md are what FlopCounterMode measures
    assert f_q1 == attention_flops('quantify', n, dims, heads)
    assert f_s1 == attention_flops('standard', n, dims, heads)


def test_paper_config_self_attention_flops_drop_10x():
    """200x200 BEV, 256 dims, 8 heads (the formulas are checked against FlopCounterMode above)."""
    n = 200 * 200
    ratio = attention_flops('standard', n, 256, 8) / attention_flops('quantify', n, 256, 8)
    assert ratio >= 10


@pytest.mark.parametrize('kind', ['standard', 'quantify'])
def test_meta_device_count_equals_real_count(kind):
    """The benchmark counts on the meta device; it must agree with a real CPU run."""
    from bevstack.benchmarks.attention import KINDS, measure_self_attention
    torch.manual_seed(0)
    attn = ATTENTION.build(dict(type=KINDS[kind], embed_dims=32, num_heads=4))
    real = _flops(attn, torch.randn(1, 96, 32), query_pos=torch.randn(1, 96, 32))
    assert measure_self_attention(kind, 96, 32, 4, device='meta') == real


def test_quantify_key_side_correlation():
    """Nk != Nq: out = proj(Q softmax(tau K_hat^T K_hat)^T), one row per query; forced sides work."""
    torch.manual_seed(2)
    attn = ATTENTION.build(dict(type='QuantifyAttention', embed_dims=8, num_heads=1)).eval()
    x, mem = torch.randn(1, 5, 8), torch.randn(1, 11, 8)
    q, k = attn.q_proj(x)[0], attn.k_proj(mem)[0]
    k_hat = k / k.norm(dim=0, keepdim=True)
    expected = attn.out_proj(q @ torch.softmax(k_hat.T @ k_hat, dim=-1).T)[None]
    torch.testing.assert_close(attn(x, mem), expected)
    forced = ATTENTION.build(dict(type='QuantifyAttention', embed_dims=8, num_heads=1,
                                  correlation='key')).eval()
    forced.load_state_dict(attn.state_dict())
    same_len = torch.randn(1, 5, 8)
    k2 = attn.k_proj(same_len)[0]
    k2_hat = k2 / k2.norm(dim=0, keepdim=True)
    expected2 = attn.out_proj(q @ torch.softmax(k2_hat.T @ k2_hat, dim=-1).T)[None]
    torch.testing.assert_close(forced(x, same_len), expected2)
    query_side = ATTENTION.build(dict(type='QuantifyAttention', embed_dims=8, num_heads=1,
                                      correlation='query'))
    with pytest.raises(ValueError, match='Nk == Nq'):
        query_side(x, mem)
