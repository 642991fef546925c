"""Measure attention FLOPs with ``FlopCounterMode`` (on the meta device: nothing is allocated,
so standard attention at 40k tokens can be counted without forming its 40k x 40k matrix).

    python -m bevstack.models.attention.flops --tokens 40000 --dims 256 --heads 8 [--encoder]
"""
import argparse
import json
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from bevstack.registry import ATTENTION
from .quantify import attention_flops

KINDS = {'standard': 'MultiheadAttention', 'quantify': 'QuantifyAttention'}


def count_flops(module: torch.nn.Module, *inputs, **kwargs) -> int:
    """Forward FLOPs of ``module(*inputs, **kwargs)`` as FlopCounterMode counts them."""
    with FlopCounterMode(display=False) as counter:
        module(*inputs, **kwargs)
    return counter.get_total_flops()


def measure_self_attention(kind: str, tokens: int, dims: int, heads: int,
                           device: str = 'meta') -> int:
    """FLOPs of one self-attention (with a positional embedding) over ``tokens`` queries."""
    with torch.device(device):
        attn = ATTENTION.build(dict(type=KINDS[kind], embed_dims=dims, num_heads=heads)).eval()
        query, pos = torch.randn(1, tokens, dims), torch.randn(1, tokens, dims)
    return count_flops(attn, query, query_pos=pos)


def measure_encoder(kind: str, img_hw=(928, 1600), num_cams: int = 6, strides=(8, 16, 32, 64),
                    device: str = 'meta', **encoder_cfg) -> int:
    """FLOPs of a whole ``QuantifyBEVEncoder`` (paper config by default) with ``kind`` self-attention.

    ``grid_sample`` has no FlopCounterMode rule, so the bilinear sampling itself is not counted.
    """
    from bevstack.registry import ENCODERS
    cfg = dict(type='QuantifyBEVEncoder', self_attn=dict(type=KINDS[kind], num_heads=8))
    cfg.update(encoder_cfg)
    with torch.device(device):
        enc = ENCODERS.build(cfg).eval()
        feats = [torch.randn(1, num_cams, enc.embed_dims, -(-img_hw[0] // s), -(-img_hw[1] // s))
                 for s in strides]
        ego2img = torch.randn(1, num_cams, 4, 4)
    return count_flops(enc, feats, ego2img, img_hw)


@torch.no_grad()
def self_attention_latency_ms(kind: str, tokens: int, dims: int, heads: int, runs: int = 5,
                              device: str = 'cpu') -> float:
    """Median wall time (ms) of one self-attention forward over ``runs`` runs (after a warm-up)."""
    attn = ATTENTION.build(dict(type=KINDS[kind], embed_dims=dims, num_heads=heads)).eval().to(device)
    query = torch.randn(1, tokens, dims, device=device)
    pos = torch.randn(1, tokens, dims, device=device)
    times = []
    for idx in range(runs + 1):
        if device == 'cuda':
            torch.cuda.synchronize()
        start = time.perf_counter()
        attn(query, query_pos=pos)
        if device == 'cuda':
            torch.cuda.synchronize()
        if idx:  # the first run warms up
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tokens', type=int, default=200 * 200)
    parser.add_argument('--dims', type=int, default=256)
    parser.add_argument('--heads', type=int, default=8)
    parser.add_argument('--layers', type=int, default=6, help='encoder layers (for totals)')
    parser.add_argument('--encoder', action='store_true',
                        help='also count the whole paper-config encoder (200x200, 6 layers, '
                             '6 cameras of 928x1600, FPN strides 8-64)')
    parser.add_argument('--latency', action='store_true',
                        help='also time one self-attention forward (median of --runs)')
    parser.add_argument('--runs', type=int, default=5)
    parser.add_argument('--device', default='cpu', help='device for --latency')
    args = parser.parse_args()
    row = dict(tokens=args.tokens, dims=args.dims, heads=args.heads)
    for kind in KINDS:
        measured = measure_self_attention(kind, args.tokens, args.dims, args.heads)
        row[f'{kind}_gflops'] = measured / 1e9
        row[f'{kind}_formula_gflops'] = attention_flops(kind, args.tokens, args.dims, args.heads) / 1e9
        row[f'{kind}_self_attn_all_layers_gflops'] = args.layers * measured / 1e9
    row['ratio_standard_over_quantify'] = row['standard_gflops'] / row['quantify_gflops']
    if args.latency:
        for kind in KINDS:
            row[f'{kind}_latency_ms_median'] = self_attention_latency_ms(
                kind, args.tokens, args.dims, args.heads, args.runs, args.device)
        row['latency_ratio_quantify_over_standard'] = (row['quantify_latency_ms_median']
                                                       / row['standard_latency_ms_median'])
    if args.encoder:
        for kind in KINDS:
            row[f'whole_encoder_{kind}_gflops'] = measure_encoder(kind) / 1e9
        row['whole_encoder_ratio'] = (row['whole_encoder_standard_gflops']
                                      / row['whole_encoder_quantify_gflops'])
    print(json.dumps(row))


if __name__ == '__main__':
    import bevstack.models  # noqa: F401  (registers every module)
    main()
