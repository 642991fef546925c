"""Parameters, GFLOPs, latency, FPS and peak memory of a model config (one sample per forward).

    python tools/benchmark.py CONFIG [--checkpoint C] [--samples N] [--device cpu|cuda]
                              [--compare OTHER_CONFIG] [--rounds R] [--flops-only] [--img-size H W]
                              [--stream N]

The last printed line is one JSON object: ``params_m``, ``gflops`` (``FlopCounterMode``, one
sample), ``latency_ms_median``, ``fps``, ``peak_mem_mb`` and breakdowns. With ``--compare`` both
configs run in alternating subprocesses (``--rounds`` each) and the JSON adds ``compare`` and
``ratios`` (this config / the other). Input is a sample of the config's dataset when one can be
built, else random images of ``img_size`` (or ``--img-size``) with a 6-camera ring rig; the
JSON's ``input`` says which. FLOPs are counted on the meta device (shapes only, no compute).

Streaming (``--stream N``, automatic for a model with a streaming cache such as the temporal
configs): N consecutive key frames of one fake scene (timestamps 0.5 s apart, ego driving forward
at 5 m/s) are fed in order; the frames before the cache holds its full history are warm-up and
the latency is the median over the rest (``stream`` in the JSON says how many). The same frames
work for a single-frame config, so ``--stream N --compare`` gives a side-by-side per-frame ratio.

A CoarseFineBEVDetector config with ``--compare`` (its dense twin) runs bevstack/benchmarks/semelev.py:
the JSON adds ``view_transform_peak_mem_mb``, ``view_transform_ms_median``, ``train_step_ms_median`` and
``train_peak_mem_mb`` for both configs (docs/semelev.md).
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import resource
import statistics
import subprocess
import sys
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bevstack.models  # noqa: E402,F401  (registers every model component)
from bevstack.benchmarks.rig import ring_rig  # noqa: E402
from bevstack.config import Config, parse_cfg_options  # noqa: E402
from bevstack.cli import add_debug_flag, epilog, run, tool_main  # noqa: E402
from bevstack.constants import CAMERAS  # noqa: E402
from bevstack.errors import UsageError  # noqa: E402
from bevstack.registry import MODELS  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=epilog('python tools/benchmark.py configs/quantify/quantify_r18_synthetic_tiny.py '
                                              '--samples 3 --threads 1'))
    p.add_argument('config', help='config file (.py) of the model to measure')
    p.add_argument('--checkpoint', help='a state dict (.pth) to load into the model')
    p.add_argument('--samples', type=int, default=5, help='timed forward passes (median reported)')
    p.add_argument('--warmup', type=int, default=1, help='untimed forward passes first (1)')
    p.add_argument('--device', choices=('cpu', 'cuda'), default='cpu', help='where to run (cpu)')
    p.add_argument('--img-size', type=int, nargs=2, metavar=('H', 'W'), help='override img_size')
    p.add_argument('--flops-only', action='store_true', help='count params and FLOPs, skip timing')
    p.add_argument('--compare', help='a second config (e.g. the std-attn twin) measured alternately')
    p.add_argument('--rounds', type=int, default=3, help='alternating subprocess rounds with --compare')
    p.add_argument('--threads', type=int, default=None, help='torch.set_num_threads for timing')
    p.add_argument('--stream', type=int, default=None, metavar='N',
                   help='feed N consecutive frames of one fake scene and time those after the cache is '
                        'warm (default for a streaming model: its history length + --samples)')
    p.add_argument('--pipeline', action='store_true',
                   help='drivable configs: per-stage medians (segmentation, stereo, rejection, contour) '
                        'and peak RSS on a rendered off-road pair (docs/drivable.md)')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='config overrides, e.g. model.bev_encoder.bev_h=100')
    p.add_argument('--train-step', action='store_true',
                   help='IndoorBEV configs: peak memory of one loss + backward (train_peak_mem_mb) instead of timing')
    p.add_argument('--with-cp', action='store_true',
                   help='IndoorBEV configs: the backbone with activation checkpointing (model.backbone.with_cp)')
    from bevstack.deploy.backend import add_backend_args
    add_backend_args(p)  # --backend onnxruntime --onnx DIR/model.onnx: time the exported model
    add_debug_flag(p)
    return p.parse_args(argv)


# ------------------------------------------------------------------------- config
def load_config(path: str, options=()):
    """(config dict, note): the resolved config with the overrides merged."""
    cfg, note = Config.fromfile(path), 'full config'
    cfg.merge_from_dict(parse_cfg_options(options))
    return cfg.to_dict(), note + (f'; overrides {list(options)}' if options else '')


# -------------------------------------------------------------------------- input
def random_batch(hw) -> dict:
    h, w = hw
    g = torch.Generator().manual_seed(0)
    return dict(img=torch.randn(1, len(CAMERAS), 3, h, w, generator=g), ego2img=ring_rig(h, w)[None],
                metas=[dict(sample_token='benchmark', img_shape=(h, w))])


STREAM_STEP_US, STREAM_SPEED = 500_000, 5.0  # 2 Hz key frames, ego at 5 m/s along +x


def stream_batches(batch: dict, n: int, noise: bool) -> list:
    """n batches of one fake scene from ``batch``: fresh noise images (``noise``) or the same
    sample's images, metas with scene_token, frame_idx, timestamps 0.5 s apart and forward-moving
    ego2global poses (what a streaming model's cache needs)."""
    from bevstack import geometry
    g = torch.Generator().manual_seed(1)
    base = dict((batch.get('metas') or [{}])[0])
    frames = []
    for t in range(n):
        pose = geometry.make_transform([STREAM_SPEED * STREAM_STEP_US * 1e-6 * t, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
        meta = dict(base, sample_token=f'benchmark-{t}', scene_token='benchmark-scene', frame_idx=t,
                    timestamp=1_000_000_000 + STREAM_STEP_US * t, ego2global=pose.tolist())
        meta.pop('prev', None)
        img = torch.randn(batch['img'].shape, generator=g) if noise and t else batch['img']
        frames.append(dict(batch, img=img, metas=[meta]))
    return frames


def stream_warmup(model, warmup: int) -> int:
    """Frames before a streaming model's cache holds its full history (frame t sees min(t, k)
    previous frames), at least ``warmup``."""
    from bevstack.models.temporal.streaming import is_streaming_model
    if not is_streaming_model(model):
        return warmup
    return max([warmup] + [int(getattr(m, 'num_history', 0)) for m in model.modules() if hasattr(m, 'stream_history')])


def time_stream(model, frames, device, warm) -> list:
    """Predict the frames in order (cache cleared first); ms of the frames from index ``warm`` on."""
    from bevstack.models.temporal.streaming import reset_streaming
    model = model.to(device).eval()
    reset_streaming(model)
    times = []
    with torch.inference_mode():
        for i, frame in enumerate(frames):
            frame = {k: v.to(device) if torch.is_tensor(v) else v for k, v in frame.items()}
            elapsed = timed_predict(model, frame, device)
            if i >= warm:
                times.append(elapsed)
    return times


def dataset_batch(cfg: dict):
    """First sample of the config's test/val dataset, collated; None (with the reason) when unavailable."""
    data = cfg.get('data') or {}
    ds_cfg = data.get('test') or data.get('val')
    if not ds_cfg:
        return None, 'the config defines no data.test / data.val dataset'
    try:
        from bevstack.datasets import collate
        from bevstack.registry import DATASETS
        dataset = DATASETS.build(ds_cfg)
        fn = getattr(dataset, 'collate_fn', None) or collate
        return fn([dataset[0]]), f'dataset sample ({type(dataset).__name__}, first of {len(dataset)})'
    except Exception as err:  # missing data on this machine: fall back to random input, said in the output
        return None, f'dataset unavailable ({type(err).__name__}: {str(err).splitlines()[0][:120]})'


# ------------------------------------------------------------------------ measure
def count_flops(model: torch.nn.Module, batch: dict) -> dict:
    """GFLOPs of one inference on the meta device: tensor-mode forward plus the heads that need
    another head's output run on the det head's ``max_num`` agents (the predict upper bound)."""
    meta = copy.deepcopy(model).to('meta').requires_grad_(False).eval()
    meta_batch = {k: v.to('meta') if torch.is_tensor(v) else v for k, v in batch.items()}
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        out = meta(meta_batch, mode='tensor')
        for name in meta.head_order:
            head = meta.heads[name]
            if getattr(head, 'requires', ()) and hasattr(head, 'input_proj'):
                agents = getattr(meta.heads[head.requires[0]], 'max_num', 300)
                head(out['bev'].new_zeros(agents, head.input_proj[0].in_features))
    counts = {k: sum(v.values()) / 1e9 for k, v in counter.get_flop_counts().items()}
    root = type(model).__name__
    parts = {k[len(root) + 1:]: round(v, 3) for k, v in counts.items()
             if k.startswith(root + '.') and (k.count('.') == 1 or k.startswith(root + '.heads.'))
             and k.count('.') <= 2}
    self_attn = {scope: round(sum(v for k, v in counts.items() if k.startswith(f'{root}.{scope}.')
                                  and k.endswith('.self_attn')), 3) for scope in ('bev_encoder', 'heads.det')}
    return dict(gflops=round(counter.get_total_flops() / 1e9, 3), gflops_by_part=parts,
                self_attn_gflops=self_attn)


def timed_predict(model, batch: dict, device: str) -> float:
    """Milliseconds of one ``mode='predict'`` pass (CUDA synchronised on both sides)."""
    if device == 'cuda':
        torch.cuda.synchronize()
    start = time.perf_counter()
    model(batch, mode='predict')
    if device == 'cuda':
        torch.cuda.synchronize()
    return (time.perf_counter() - start) * 1000


def time_predict(model, batch, device, samples, warmup) -> list:
    model = model.to(device).eval()
    batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
    times = []
    with torch.inference_mode():
        for i in range(warmup + samples):
            elapsed = timed_predict(model, batch, device)
            if i >= warmup:
                times.append(elapsed)
    return times


def load_checkpoint(model, path: str) -> str:
    state = torch.load(path, map_location='cpu', weights_only=True)
    state = state.get('state_dict', state.get('model', state)) if isinstance(state, dict) else state
    missing, unexpected = model.load_state_dict(state, strict=False)
    return f'{path}: {len(missing)} missing, {len(unexpected)} unexpected keys'


def measure(args) -> dict:
    cfg, note = load_config(args.config, args.cfg_options)
    if args.device == 'cuda' and not torch.cuda.is_available():
        raise UsageError('benchmark: --device cuda asked but torch sees no CUDA device')
    if args.threads:
        torch.set_num_threads(args.threads)
    model = MODELS.build(cfg['model'])
    ckpt = load_checkpoint(model, args.checkpoint) if args.checkpoint else 'random init'
    batch, source = (None, 'image size forced by --img-size') if args.img_size else dataset_batch(cfg)
    if batch is None:
        hw = tuple(args.img_size or cfg.get('img_size') or ())
        if len(hw) != 2:
            raise UsageError(f'benchmark: {args.config} has no img_size and no usable dataset; pass --img-size H W')
        batch, source = random_batch(hw), f'random input {hw[0]}x{hw[1]} x {len(CAMERAS)} cams ({source})'
    from bevstack.models.temporal.streaming import is_streaming_model
    stream = None
    if args.stream is not None or is_streaming_model(model):
        warm = stream_warmup(model, args.warmup)
        n = args.stream if args.stream is not None else warm + args.samples
        if n <= warm:
            raise UsageError(f'benchmark: --stream {n} leaves no timed frame: {args.config} is warm after {warm} '
                             f'frames (its history); pass --stream > {warm}')
        frames = stream_batches(batch, n, noise=source.startswith('random input'))
        batch, source = frames[0], source + f'; streamed: {n} frames of one scene'
        stream = dict(frames=n, warmup_frames=warm, timed_frames=n - warm, streaming_model=is_streaming_model(model),
                      scene=f'{STREAM_STEP_US / 1e6:g} s and {STREAM_SPEED * STREAM_STEP_US / 1e6:g} m per frame')
    result = dict(config=args.config, config_note=note, checkpoint=ckpt, input=source, device=args.device,
                  threads=torch.get_num_threads(),
                  params_m=round(sum(p.numel() for p in model.parameters()) / 1e6, 3),
                  params_by_part_m={n: round(sum(p.numel() for p in m.parameters()) / 1e6, 3)
                                    for n, m in list(model.named_children())[:3]} |
                  {f'heads.{n}': round(sum(p.numel() for p in h.parameters()) / 1e6, 3)
                   for n, h in model.heads.items()})
    result.update(count_flops(model, batch))
    if args.flops_only:
        result.update(latency_ms_median=None, fps=None, peak_mem_mb=None, timing='skipped (--flops-only)')
        if stream:
            result['stream'] = stream
        return result
    if args.device == 'cuda':
        torch.cuda.reset_peak_memory_stats()
    if stream:
        if args.backend != 'torch':
            raise SystemExit('benchmark: --backend onnxruntime times single-frame exports; streaming is eager only '
                             '(docs/deployment.md)')
        times = time_stream(model, frames, args.device, stream['warmup_frames'])
        result['stream'] = stream
    else:
        from bevstack.deploy.backend import select_backend
        try:
            predictor = select_backend(args.backend, model, args.onnx, args.threads)
        except (ValueError, ImportError, FileNotFoundError) as err:
            raise SystemExit(f'benchmark: {err}')
        result['backend'] = args.backend if args.backend == 'torch' else f'{args.backend} ({args.onnx})'
        rig = (getattr(getattr(predictor, 'manifest', None), 'hit_sets', None) or {}).get('reference_ego2img')
        if rig is not None:  # an export with baked hit sets refuses the ring rig: time it on its own rig
            batch = dict(batch, ego2img=torch.tensor(rig, dtype=torch.float32)[None])
        times = time_predict(predictor, batch, args.device, args.samples, args.warmup)
    median = statistics.median(times)
    peak = (torch.cuda.max_memory_allocated() / 2 ** 20 if args.device == 'cuda'
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    result.update(latency_ms_all=[round(t, 1) for t in times], latency_ms_median=round(median, 2),
                  fps=round(1000 / median, 3), peak_mem_mb=round(peak, 1),
                  peak_mem_kind='cuda max_memory_allocated' if args.device == 'cuda' else 'process max RSS')
    return result


def _subprocess_run(config: str, argv: list) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), config] + argv
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f'benchmark of {config} failed:\n{proc.stderr[-3000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _strip_args(argv: list, drop_with_value: tuple, positional: str) -> list:
    """argv without the named flags (``--f v`` or ``--f=v``) and without the first ``positional``."""
    out, skip, seen = [], False, False
    for arg in argv:
        if skip:
            skip = False
        elif arg in drop_with_value:
            skip = True
        elif arg.split('=', 1)[0] in drop_with_value:
            continue
        elif arg == positional and not seen:
            seen = True
        else:
            out.append(arg)
    return out


def compare(args, argv) -> dict:
    """Alternate A, B subprocess runs ``rounds`` times; medians of the per-run medians."""
    passthrough = _strip_args(argv, drop_with_value=('--compare', '--rounds'), positional=args.config)
    runs = {args.config: [], args.compare: []}
    for r in range(args.rounds):
        for cfg in (args.config, args.compare):
            runs[cfg].append(_subprocess_run(cfg, passthrough))
            print(f'round {r + 1}/{args.rounds} {cfg}: {runs[cfg][-1].get("latency_ms_median")} ms', flush=True)
    summary = {}
    for cfg, results in runs.items():
        res = dict(results[0])
        if not args.flops_only:
            res['latency_ms_median'] = round(statistics.median(x['latency_ms_median'] for x in results), 2)
            res['latency_ms_per_round'] = [x['latency_ms_median'] for x in results]
            res['fps'] = round(1000 / res['latency_ms_median'], 3)
            res['peak_mem_mb'] = max(x['peak_mem_mb'] for x in results)
        summary[cfg] = res
    main, other = summary[args.config], summary[args.compare]
    ratios = {k: round(main[k] / other[k], 4) for k in ('params_m', 'gflops', 'latency_ms_median', 'fps', 'peak_mem_mb')
              if main.get(k) and other.get(k)}
    ratios['bev_encoder_self_attn_gflops'] = round(main['self_attn_gflops']['bev_encoder'] /
                                                   max(other['self_attn_gflops']['bev_encoder'], 1e-12), 5)
    return dict(main, compare=other, ratios=ratios, ratio_definition=f'{args.config} / {args.compare}')


def pipeline(args) -> int:
    """``--pipeline``: the drivable pipeline's stages (bevstack/benchmarks/drivable_pipeline.py)."""
    from bevstack.benchmarks.drivable_pipeline import run_pipeline_benchmark
    cfg, note = load_config(args.config, args.cfg_options)
    if args.threads:
        torch.set_num_threads(args.threads)
    model = MODELS.build(cfg['model'])
    if args.checkpoint:
        from bevstack.engine import load_checkpoint, load_model_weights
        load_model_weights(model, load_checkpoint(args.checkpoint, torch.device('cpu')), strict=True,
                           source=args.checkpoint)
    h, w = args.img_size or tuple(cfg.get('img_wh', (640, 480)))[::-1]
    result = run_pipeline_benchmark(model, (int(w), int(h)), args.samples, args.warmup, args.device,
                                    trained=bool(args.checkpoint))
    result['config'] = args.config
    for key, value in result.items():
        print(f'{key:>28}: {value}')
    print(json.dumps(result))
    return 0


def indoorbev(args, cfg, note) -> int:
    """A LidarMaskBEVDetector config: per-stage medians and backbone GFLOPs (bevstack/benchmarks/indoorbev.py)."""
    from bevstack.benchmarks.indoorbev import run_indoorbev_benchmark
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.with_cp:
        cfg['model']['backbone']['with_cp'] = True
    result = dict(config=args.config, config_note=note, **run_indoorbev_benchmark(
        MODELS.build(cfg['model']), cfg, args.samples, args.warmup, args.device, args.train_step, args.flops_only))
    for key, value in result.items():
        print(f'{key:>22}: {value}')
    print(json.dumps(result))
    return 0


# The families whose exports another script times side by side with eager (docs/benchmarks_deploy.md)
FAMILY_ORT_BENCHMARKS = {'CoarseFineBEVDetector': 'tools/benchmark_deploy_maps.py',
                         'ImageSegmentor': 'tools/benchmark_deploy_maps.py',
                         'LidarMaskBEVDetector': 'python -m bevstack.deploy.indoorbev_bench'}


def check_backend_family(args) -> None:
    """--backend onnxruntime here times the camera detector's single-frame export; other families: UsageError."""
    model_type = (load_config(args.config, args.cfg_options)[0].get('model') or {}).get('type')
    if model_type in FAMILY_ORT_BENCHMARKS:
        raise UsageError(f'benchmark: --backend {args.backend} times the camera detector\'s single-frame export; a '
                         f'{model_type} export is timed against eager by {FAMILY_ORT_BENCHMARKS[model_type]} '
                         '(docs/benchmarks_deploy.md)')


@tool_main
def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if args.pipeline:
        return pipeline(args)
    if args.backend != 'torch':
        check_backend_family(args)
    from bevstack.benchmarks import semelev
    if args.compare and semelev.is_coarse_fine_config(args.config):  # sparse vs dense twin (docs/semelev.md)
        args.img_size = args.img_size or (240, 320)
        result = semelev.flat_result(semelev.compare(args))
        print(f'{"ratios":>18}: {result["ratios"]}')
        print(json.dumps(result))
        return 0
    cfg, note = load_config(args.config, args.cfg_options)
    if (cfg.get('model') or {}).get('type') == 'LidarMaskBEVDetector':
        return indoorbev(args, cfg, note)
    result = compare(args, argv) if args.compare else measure(args)
    for key in ('params_m', 'gflops', 'latency_ms_median', 'fps', 'peak_mem_mb', 'input'):
        print(f'{key:>18}: {result.get(key)}')
    if 'ratios' in result:
        print(f'{"ratios":>18}: {result["ratios"]}')
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    run(main)
