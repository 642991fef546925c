"""Side-by-side streaming latency of a temporal config and its single-frame twin (one process).

    python tools/benchmark_parts.py temporal [--single CFG] [--temporal CFG]
        [--frames 6] [--rounds 3] [--threads N] [--device cpu|cuda] [--img-size H W]
        [--temporal-options model.bev_encoder.fusion.type=ConcatConvFusion]

Both models (random init, eval) predict the same synthetic scene frame by frame (B=1: ego
driving at 5 m/s, 2 Hz key frames, a 6-camera ring rig); the temporal model streams its history
from the cache.  The two models alternate frame by frame on the same input; each round drops its
first frame (warm-up, and the temporal model's cache is empty there).  Prints one JSON line: per-model median per-frame
latency, the ratio temporal / single, parameters and (CUDA) peak memory.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch

from bevstack import geometry
from bevstack.config import Config, parse_cfg_options
from bevstack.models.temporal.streaming import reset_streaming
from bevstack.registry import MODELS
from bevstack.benchmarks.timing import timed_ms

from .rig import ring_rig

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--single', default='configs/quantify/quantify_r18_synthetic_tiny.py')
    p.add_argument('--temporal', default='configs/quantify/quantify_r18_synthetic_tiny_temporal.py')
    p.add_argument('--frames', type=int, default=6, help='frames per round (the first is warm-up)')
    p.add_argument('--rounds', type=int, default=3)
    p.add_argument('--threads', type=int, default=None)
    p.add_argument('--device', choices=('cpu', 'cuda'), default='cpu')
    p.add_argument('--temporal-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='overrides of the temporal config, e.g. model.bev_encoder.fusion.type=ConcatConvFusion')
    p.add_argument('--parts', action='store_true',
                   help='time the fusion modules and the warp alone (100 x 100 x 64 BEV, 4 frames) instead')
    p.add_argument('--img-size', type=int, nargs=2, metavar=('H', 'W'), default=None,
                   help="network input (default: the config's img_size / input_size)")
    return p.parse_args(argv)


def scene_frames(n: int, hw, device) -> list:
    """n B=1 batches of one scene: noise images, ring rig, poses 2.5 m apart, 0.5 s apart."""
    g = torch.Generator().manual_seed(0)
    rig = ring_rig(*hw)[None].to(device)
    frames = []
    for t in range(n):
        pose = geometry.make_transform([2.5 * t, 0.0, 0.0], geometry.yaw_to_quat(0.02 * t))
        frames.append(dict(img=torch.randn(1, 6, 3, *hw, generator=g).to(device), ego2img=rig,
                           metas=[dict(sample_token=f'bench-{t}', scene_token='bench', frame_idx=t,
                                       timestamp=1_000_000_000 + 500_000 * t, ego2global=pose.tolist(),
                                       bev_aug=np.eye(4).tolist(), img_shape=tuple(hw))]))
    return frames


def time_rounds(models: dict, frames: list, device: str, rounds: int):
    """Frame by frame, the models alternate on the same frame (machine-load drift hits both alike);
    the first frame of each round is dropped.  Returns per-model times and (CUDA) peak memory."""
    times = {name: [] for name in models}
    peak = {}
    with torch.inference_mode():
        for _ in range(rounds):
            for model in models.values():
                reset_streaming(model)
            for i, batch in enumerate(frames):
                for name, model in models.items():
                    if device == 'cuda':
                        torch.cuda.reset_peak_memory_stats()
                    ms = timed_ms(lambda: model(dict(batch), mode='predict'), device)
                    if device == 'cuda':
                        peak[name] = max(peak.get(name, 0.0), round(torch.cuda.max_memory_allocated() / 2 ** 20, 1))
                    if i:
                        times[name].append(ms)
    return times, peak


def time_parts(repeats: int = 7) -> dict:
    """Median ms of each fusion, the motion cost volume and of warping 4 frames, on a (1, 64, 100, 100) BEV."""
    from bevstack.models.temporal.bev_warp import warp_bev
    from bevstack.models.temporal.fusion import ConcatConvFusion, TemporalSelfAttention
    from bevstack.models.temporal.motion_correlation import BEVMotionCorrelation
    g = torch.Generator().manual_seed(0)
    cur, hist = torch.randn(1, 64, 100, 100, generator=g), torch.randn(1, 4, 64, 100, 100, generator=g)
    valid = torch.ones(1, 4, dtype=torch.bool)
    rel = torch.eye(4, dtype=torch.float64).repeat(4, 1, 1)
    rel[:, 0, 3] = 2.0
    tsa = TemporalSelfAttention(64, 4).eval()
    values = tsa.project_frames(hist[0])[None]  # what the streaming cache holds per frame
    calls = dict(TemporalSelfAttention=lambda: tsa(cur, hist, valid),
                 TemporalSelfAttention_folded_cached_values=lambda: tsa.forward_folded(
                     cur, values, hist[:, -1], valid, rel[None], (-40.0, -40.0, 40.0, 40.0)),
                 ConcatConvFusion=lambda f=ConcatConvFusion(64, 4).eval(): f(cur, hist, valid),
                 warp_bev_4_frames=lambda: warp_bev(hist[0], rel, (-40.0, -40.0, 40.0, 40.0)),
                 BEVMotionCorrelation=lambda m=BEVMotionCorrelation(64).eval(): m(cur, hist[:, -1], valid[:, -1]))
    out = {}
    with torch.inference_mode():
        for name, call in calls.items():
            call()
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                call()
                times.append((time.perf_counter() - start) * 1000)
            out[name] = round(statistics.median(times), 1)
    return out


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.parts:
        result = dict(parts_ms_median=time_parts(), threads=torch.get_num_threads())
        print(json.dumps(result))
        return result
    cfgs = {}
    for name, path, options in (('single', args.single, []), ('temporal', args.temporal, args.temporal_options)):
        cfg = Config.fromfile(os.path.join(REPO, path))
        cfg.merge_from_dict(parse_cfg_options(options))
        cfgs[name] = cfg.to_dict()
    hw = tuple(args.img_size or cfgs['single'].get('img_size') or cfgs['single'].get('input_size'))
    models = {}
    for name, cfg in cfgs.items():
        torch.manual_seed(0)
        models[name] = MODELS.build(cfg['model']).to(args.device).eval()
    frames = scene_frames(args.frames, hw, args.device)
    times, peak = time_rounds(models, frames, args.device, args.rounds)
    med = {name: statistics.median(t) for name, t in times.items()}
    pair = statistics.median(t / s for t, s in zip(times['temporal'], times['single']))
    result = dict(single=args.single, temporal=args.temporal, temporal_options=args.temporal_options,
                  input_hw=hw, device=args.device,
                  threads=torch.get_num_threads(), frames_timed=len(times['single']),
                  latency_ms_median={k: round(v, 2) for k, v in med.items()},
                  latency_ms_all={k: [round(x, 1) for x in v] for k, v in times.items()},
                  ratio_temporal_over_single=round(med['temporal'] / med['single'], 4),
                  ratio_median_of_frame_pairs=round(pair, 4),
                  params_m={k: round(sum(p.numel() for p in m.parameters()) / 1e6, 3) for k, m in models.items()},
                  peak_mem_mb=peak or 'CPU: see process max RSS (not separable per model in one process)',
                  max_rss_mb=round(__import__('resource').getrusage(0).ru_maxrss / 1024, 1))
    print(json.dumps(result))
    return result


if __name__ == '__main__':
    main()
