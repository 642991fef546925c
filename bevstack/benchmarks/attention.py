"""Attention benchmarks: FLOPs with ``FlopCounterMode`` and CPU/GPU latency, Quantify vs standard.

FLOPs are counted on the meta device (nothing is allocated), so standard attention at 40k
tokens is counted without forming its 40k x 40k matrix.  Prints one JSON line.

    python tools/benchmark_parts.py attention [--tokens 40000] [--encoder] [--latency]
        [--encoder-latency --bev 50 --dims 128]
"""
import argparse
import json

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from bevstack.geometry import camera_ego2img
from bevstack.registry import ATTENTION, ENCODERS
from bevstack.models.attention.quantify import attention_flops
from bevstack.benchmarks.timing import median_ms

KINDS = {'standard': 'MultiheadAttention', 'quantify': 'QuantifyAttention'}
PAPER_IMG_HW = (928, 1600)  # 1600 x 900 padded to a multiple of 32
FPN_STRIDES = (8, 16, 32, 64)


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


def camera_ring_ego2img(img_hw, num_cams: int = 6, fov_deg: float = 70.0) -> torch.Tensor:
    """(1, N_cam, 4, 4) ego2img of cameras 1.6 m high, evenly spaced in yaw (a nuScenes-like rig)."""
    height, width = img_hw
    focal = width / 2 / np.tan(np.radians(fov_deg / 2))
    intrinsic = np.array([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
    mats = []
    for idx in range(num_cams):
        yaw = 2 * np.pi * idx / num_cams
        forward, right = np.array([np.cos(yaw), np.sin(yaw), 0]), np.array([np.sin(yaw), -np.cos(yaw), 0])
        cam2ego = np.eye(4)
        cam2ego[:3, :3] = np.stack([right, [0, 0, -1.0], forward], axis=1)  # x right, y down, z fwd
        cam2ego[:3, 3] = (0.0, 0.0, 1.6)
        mats.append(camera_ego2img(intrinsic, cam2ego))
    return torch.tensor(np.stack(mats), dtype=torch.float32)[None]


def _encoder_inputs(enc, img_hw, num_cams: int = 6):
    feats = [torch.randn(1, num_cams, enc.embed_dims, -(-img_hw[0] // s), -(-img_hw[1] // s))
             for s in FPN_STRIDES]
    return feats, camera_ring_ego2img(img_hw, num_cams)


def _encoder(kind: str, **encoder_cfg):
    cfg = dict(type='QuantifyBEVEncoder', self_attn=dict(type=KINDS[kind], num_heads=8))
    cfg.update(encoder_cfg)
    return ENCODERS.build(cfg).eval()


def measure_encoder(kind: str, img_hw=PAPER_IMG_HW, device: str = 'meta', **encoder_cfg) -> int:
    """FLOPs of a whole ``QuantifyBEVEncoder`` (paper config by default) with ``kind`` self-attention.

    ``grid_sample`` has no FlopCounterMode rule, so the bilinear sampling itself is not counted.
    """
    with torch.device(device):
        enc = _encoder(kind, **encoder_cfg)
        feats, ego2img = _encoder_inputs(enc, img_hw)
    return count_flops(enc, feats, ego2img, img_hw)


@torch.no_grad()
def self_attention_latency_ms(kind: str, tokens: int, dims: int, heads: int, runs: int = 5,
                              device: str = 'cpu') -> float:
    """Median wall time (ms) of one self-attention forward."""
    attn = ATTENTION.build(dict(type=KINDS[kind], embed_dims=dims, num_heads=heads)).eval().to(device)
    query, pos = torch.randn(2, 1, tokens, dims, device=device)
    return median_ms(lambda: attn(query, query_pos=pos), runs, device=device)[0]


@torch.no_grad()
def encoder_latency_ms(kind: str, bev: int, dims: int, layers: int, img_hw, runs: int = 3,
                       device: str = 'cpu', gather_hits: bool = True) -> float:
    """Median wall time (ms) of one encoder forward on a 6-camera ring with random features."""
    torch.manual_seed(0)
    enc = _encoder(kind, embed_dims=dims, bev_h=bev, bev_w=bev, num_layers=layers,
                   ffn_dims=2 * dims, cross_attn=dict(type='SpatialCrossAttention', num_points=4,
                                                      num_heads=8, gather_hits=gather_hits)).to(device)
    feats, ego2img = _encoder_inputs(enc, img_hw)
    feats, ego2img = [f.to(device) for f in feats], ego2img.to(device)
    return median_ms(lambda: enc(feats, ego2img, img_hw), runs, device=device)[0]


def main(argv=None) -> dict:
    import bevstack.models  # noqa: F401  (registers every module)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--tokens', type=int, default=200 * 200)
    parser.add_argument('--dims', type=int, default=256)
    parser.add_argument('--heads', type=int, default=8)
    parser.add_argument('--layers', type=int, default=6, help='encoder layers')
    parser.add_argument('--encoder', action='store_true',
                        help='count the whole paper-config encoder (200x200, 6 layers, 6 cameras '
                             'of 928x1600, FPN strides 8-64)')
    parser.add_argument('--latency', action='store_true', help='time one self-attention')
    parser.add_argument('--encoder-latency', action='store_true',
                        help='time a whole encoder of --bev x --bev cells, --dims, --layers on '
                             '--img-h x --img-w inputs')
    parser.add_argument('--sca-gather-ab', action='store_true',
                        help='with --encoder-latency: also time the Quantify encoder with '
                             'SpatialCrossAttention(gather_hits=False)')
    parser.add_argument('--bev', type=int, default=50)
    parser.add_argument('--img-h', type=int, default=128)
    parser.add_argument('--img-w', type=int, default=352)
    parser.add_argument('--runs', type=int, default=5)
    parser.add_argument('--device', default='cpu', help='device of the latency runs')
    args = parser.parse_args(argv)
    row = dict(tokens=args.tokens, dims=args.dims, heads=args.heads)
    for kind in KINDS:
        row[f'{kind}_gflops'] = measure_self_attention(kind, args.tokens, args.dims, args.heads) / 1e9
        row[f'{kind}_formula_gflops'] = attention_flops(kind, args.tokens, args.dims, args.heads) / 1e9
    row['flops_ratio_standard_over_quantify'] = row['standard_gflops'] / row['quantify_gflops']
    if args.encoder:
        for kind in KINDS:
            row[f'paper_encoder_{kind}_gflops'] = measure_encoder(kind) / 1e9
        row['paper_encoder_flops_ratio'] = (row['paper_encoder_standard_gflops']
                                            / row['paper_encoder_quantify_gflops'])
    if args.latency:
        for kind in KINDS:
            row[f'{kind}_latency_ms_median'] = self_attention_latency_ms(
                kind, args.tokens, args.dims, args.heads, args.runs, args.device)
        row['latency_ratio_quantify_over_standard'] = (row['quantify_latency_ms_median']
                                                       / row['standard_latency_ms_median'])
    if args.encoder_latency:
        hw = (args.img_h, args.img_w)
        for kind in KINDS:
            row[f'encoder_{kind}_latency_ms_median'] = encoder_latency_ms(
                kind, args.bev, args.dims, args.layers, hw, args.runs, args.device)
        row['encoder_latency_ratio_quantify_over_standard'] = (
            row['encoder_quantify_latency_ms_median'] / row['encoder_standard_latency_ms_median'])
        if args.sca_gather_ab:
            row['encoder_quantify_no_gather_latency_ms_median'] = encoder_latency_ms(
                'quantify', args.bev, args.dims, args.layers, hw, args.runs, args.device,
                gather_hits=False)
            row['sca_gather_speedup'] = (row['encoder_quantify_no_gather_latency_ms_median']
                                         / row['encoder_quantify_latency_ms_median'])
    print(json.dumps(row))
    return row


if __name__ == '__main__':
    main()
