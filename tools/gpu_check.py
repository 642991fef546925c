"""The first CUDA run, in ~8 minutes on one GPU: prints one JSON line (docs/deployment.md, GPU check).

    python tools/gpu_check.py [--dry-run] [--world ROOT --info PATH] [--out FILE]

Sections (each records its own error instead of stopping the others):
  r50_inference: the r50 paper model (configs/_base_/models/quantify_r50.py) on synthetic full-resolution
                 input (6 x 900 x 1600), FPS in fp32 and under float16 autocast (AMP);
  r50_train_step: one AMP training step (forward + backward + AdamW, GradScaler) on a synthetic batch:
                 seconds and peak memory (the project has no gradient checkpointing: recorded as such);
  tiny_compile:  the tiny config, eager vs ``torch.compile`` predict latency;
  indoorbev_latency: tools/benchmark.py on the full IndoorBEV config (512 x 512, 100 queries; random weights,
                 a 20k-point random scan): per-stage medians against issue 26's <= 100 ms per scan;
  semelev_r50_inference: the r50 robot config's predict (issue 24: its inference timed on a GPU);
  cli:           2 iterations of tools/train.py then tools/test.py on the fixture world (generated unless
                 --world/--info are given), on the default device (CUDA when present).
``--dry-run``: CPU, tiny sizes, compile backend 'eager': checks the script itself in seconds (CI).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import traceback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, 'tools'))

import torch  # noqa: E402

R50 = os.path.join(ROOT, 'configs', '_base_', 'models', 'quantify_r50.py')
TINY = os.path.join(ROOT, 'configs', 'quantify', 'quantify_r18_synthetic_tiny.py')
# --dry-run: the same code paths at sizes a CPU runs in seconds
DRY_R50 = ['model.bev_encoder.bev_h=20', 'model.bev_encoder.bev_w=20', 'model.bev_encoder.num_layers=1',
           'model.heads.det.num_query=40', 'model.heads.det.num_layers=1', 'model.heads.det.max_num=20',
           'model.heads.map.map_size=(40,20)']
DRY_TINY = ['model.bev_encoder.bev_h=25', 'model.bev_encoder.bev_w=25', 'model.heads.det.max_num=20']
INDOORBEV = os.path.join(ROOT, 'configs', 'indoorbev', 'indoorbev_swin_indoor.py')
INDOORBEV_TINY = os.path.join(ROOT, 'configs', 'indoorbev', 'indoorbev_tiny_synthetic.py')
SEMELEV_R50 = os.path.join(ROOT, 'configs', 'semelev', 'pointbev_semelev_r50_robot.py')
SEMELEV_TINY = os.path.join(ROOT, 'configs', 'semelev', 'pointbev_semelev_r18_synthetic_tiny.py')


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog='example:\n  bash tools/gpu_check.sh --out gpu_check.json\n\n'
                                       'exit codes: 0 every section ran, 1 a section failed (its error is in the JSON), '
                                       '2 no CUDA device without --dry-run')
    p.add_argument('--dry-run', action='store_true', help='CPU, tiny sizes, seconds (what CI runs)')
    p.add_argument('--world', help='a synthetic world root for the cli section (default: generate one)')
    p.add_argument('--info', help='its info cache (with --world)')
    p.add_argument('--out', help='also write the JSON to this file')
    p.add_argument('--skip', nargs='+', default=[], choices=tuple(SECTIONS),
                   help='sections to leave out')
    return p.parse_args(argv)


def build(config: str, options, device):
    from bevstack.config import Config, parse_cfg_options
    from bevstack.engine import build_model
    from bevstack.engine.build import register_builtins
    register_builtins()
    cfg = Config.fromfile(config)
    cfg.merge_from_dict(parse_cfg_options(list(options)))
    return cfg.to_dict(), build_model(cfg.to_dict()['model']).to(device)


def sync(device) -> None:
    if device.type == 'cuda':
        torch.cuda.synchronize()


def timed(fn, device, warmup: int, iters: int) -> list:
    """Milliseconds of ``iters`` calls after ``warmup``."""
    out = []
    for i in range(warmup + iters):
        sync(device)
        start = time.perf_counter()
        fn()
        sync(device)
        if i >= warmup:
            out.append((time.perf_counter() - start) * 1000)
    return out


def input_batch(hw, device, batch: int = 1) -> dict:
    from bevstack.benchmarks.rig import ring_rig
    g = torch.Generator().manual_seed(0)
    return dict(img=torch.randn(batch, 6, 3, *hw, generator=g).to(device),
                ego2img=ring_rig(*hw)[None].repeat(batch, 1, 1, 1).to(device),
                metas=[dict(sample_token=f'gpu-check-{i}', img_shape=tuple(hw)) for i in range(batch)])


def r50_inference(args, device) -> dict:
    cfg, model = build(R50, DRY_R50 if args.dry_run else [], device)
    hw = (64, 112) if args.dry_run else tuple(cfg['img_size'])
    batch, n, warm = input_batch(hw, device), (1 if args.dry_run else 20), (0 if args.dry_run else 3)
    model.eval()
    out = dict(img_size=list(hw), cameras=6)
    amp_on = device.type == 'cuda'  # CPU dry run: the same code with autocast disabled (bf16 is slow on AVX2)
    with torch.inference_mode():
        fp32 = timed(lambda: model(batch, mode='predict'), device, warm, n)
        with torch.autocast(device.type, dtype=torch.float16 if amp_on else torch.bfloat16, enabled=amp_on):
            amp = timed(lambda: model(batch, mode='predict'), device, warm, n)
    for name, times in (('fp32', fp32), ('amp', amp)):
        med = statistics.median(times)
        out[name] = dict(latency_ms_median=round(med, 2), fps=round(1000 / med, 2), iters=n)
    out['amp_dtype'] = 'float16' if amp_on else 'off (CPU dry run)'
    out['target_fps_h100'] = 15.0
    return out


def train_batch(model, hw, device) -> dict:
    """A synthetic training sample for every configured head: a few random boxes, futures and a map."""
    g = torch.Generator().manual_seed(1)
    batch = input_batch(hw, device)
    m = 8
    boxes = torch.cat([torch.rand(m, 2, generator=g) * 60 - 30, torch.rand(m, 1, generator=g),
                       torch.rand(m, 3, generator=g) * 3 + 1, torch.rand(m, 1, generator=g) * 6 - 3,
                       torch.randn(m, 2, generator=g)], 1)
    map_head = model.heads['map'] if 'map' in model.heads else None
    batch.update(gt_boxes=[boxes.to(device)], gt_labels=[torch.randint(0, 10, (m,), generator=g).to(device)],
                 gt_attrs=[torch.full((m,), -1, dtype=torch.long, device=device)],
                 gt_traj=[torch.randn(m, 12, 2, generator=g).cumsum(1).to(device)],
                 gt_traj_mask=[torch.ones(m, 12, dtype=torch.bool, device=device)])
    if map_head is not None:
        shape = (1, len(map_head.class_names), *map_head.map_size)
        batch['gt_map'] = (torch.rand(shape, generator=g) > 0.9).to(torch.uint8).to(device)
    return batch


def r50_train_step(args, device) -> dict:
    cfg, model = build(R50, DRY_R50 if args.dry_run else [], device)
    hw = (64, 112) if args.dry_run else tuple(cfg['img_size'])
    batch = train_batch(model, hw, device)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    use_amp = device.type == 'cuda'
    scaler = torch.amp.GradScaler('cuda', enabled=use_amp)

    def step():
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.float16, enabled=use_amp):
            losses = model(batch, mode='loss')
            loss = sum(v for k, v in losses.items() if 'loss' in k)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()

    if device.type == 'cuda':
        torch.cuda.reset_peak_memory_stats()
    times = timed(step, device, 0 if args.dry_run else 2, 1 if args.dry_run else 8)
    peak = torch.cuda.max_memory_allocated() / 2 ** 20 if device.type == 'cuda' else None
    return dict(img_size=list(hw), step_s_median=round(statistics.median(times) / 1000, 3), amp=use_amp,
                peak_mem_mb=round(peak, 1) if peak else None, gradient_checkpointing='not available in bevstack')


def tiny_compile(args, device) -> dict:
    cfg, model = build(TINY, DRY_TINY if args.dry_run else [], device)
    hw = (64, 112) if args.dry_run else tuple(cfg['img_size'])
    batch, n = input_batch(hw, device), (1 if args.dry_run else 20)
    model.eval()
    # dry run: dynamo's 'eager' backend on the image backbone only (tracing the whole model takes a minute)
    backend, target = ('eager', 'img_backbone') if args.dry_run else ('inductor', 'model')
    if args.dry_run:
        imgs = batch['img'].flatten(0, 1)
        plain, compiled_fn = model.img_backbone, torch.compile(model.img_backbone, backend=backend)
        run_eager, run_compiled = (lambda: plain(imgs)), (lambda: compiled_fn(imgs))
    else:
        compiled_model = torch.compile(model, backend=backend)
        run_eager = lambda: model(batch, mode='predict')  # noqa: E731
        run_compiled = lambda: compiled_model(batch, mode='predict')  # noqa: E731
    with torch.inference_mode():
        eager = statistics.median(timed(run_eager, device, 1, n))
        start = time.perf_counter()
        run_compiled()  # compilation
        compile_s = time.perf_counter() - start
        comp = statistics.median(timed(run_compiled, device, 1, n))
    return dict(eager_ms=round(eager, 2), compiled_ms=round(comp, 2), ratio=round(comp / eager, 3),
                compile_backend=backend, compiled=target, first_call_s=round(compile_s, 1))


def _world(args, tmp: str):
    if args.world:
        if not args.info:
            raise ValueError('--world needs --info (the world\'s info cache)')
        return args.world, args.info
    sys.path.insert(0, os.path.join(ROOT, 'tests'))
    from fixtures_world import SYNTHETIC_KWARGS  # the test fixture world
    from bevstack.datasets.info_cache import create_info_cache
    from bevstack.datasets.synthetic import generate_world
    root = generate_world(os.path.join(tmp, 'world'), **SYNTHETIC_KWARGS)
    return str(root), create_info_cache(str(root), SYNTHETIC_KWARGS['version'], out_dir=tmp, verbose=False)


def cli(args, device) -> dict:
    """tools/train.py (2 iterations) then tools/test.py in subprocesses; both pick CUDA when present."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        root, info = _world(args, tmp)
        world_s = time.perf_counter() - start
        opts = ['data.samples_per_gpu=1', 'runner.max_epochs=1', 'runner.max_iters=2', 'lr_config.warmup_iters=1',
                'evaluation.interval=0', 'model.heads.det.max_num=20', 'log_config.interval=1']
        if args.dry_run:
            opts += ['model.bev_encoder.bev_h=25', 'model.bev_encoder.bev_w=25']
        for split in ('train', 'val', 'test'):
            opts += [f'data.{split}.data_root={root}', f'data.{split}.info_path={info}',
                     f'data.{split}.pipeline.1.final_size=(64,112)']
        wd = os.path.join(tmp, 'wd')
        out = dict(world_s=round(world_s, 1), device=str(device))
        for name, cmd in (('train', ['train.py', TINY, '--work-dir', wd, '--cfg-options', *opts]),
                          ('test', ['test.py', os.path.join(wd, 'config.py'), os.path.join(wd, 'latest.pth'),
                                    '--work-dir', os.path.join(wd, 'test')])):
            start = time.perf_counter()
            proc = subprocess.run([sys.executable, os.path.join(ROOT, 'tools', cmd[0]), *cmd[1:]], cwd=ROOT,
                                  capture_output=True, text=True, timeout=400)
            out[f'{name}_s'] = round(time.perf_counter() - start, 1)
            out[f'{name}_rc'] = proc.returncode
            if proc.returncode:
                out[f'{name}_error'] = proc.stderr[-1500:]
                return out
        with open(os.path.join(wd, 'test', 'metrics.json')) as f:
            metrics = json.load(f)
        out['metrics'] = {k: metrics[k] for k in ('det/NDS', 'map/mIoU', 'motion/minADE') if k in metrics}
        return out


def last_json_line(args: list) -> dict:
    """The last JSON line a ``python ARGS`` subprocess prints (the commands a user runs); its stderr on failure."""
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=400)
    if proc.returncode:
        raise RuntimeError(f'{" ".join(args)} exited {proc.returncode}: {proc.stderr[-1500:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def indoorbev_latency(args, device) -> dict:
    """Issue 26: the full config <= 100 ms per scan on a GPU (a 10 Hz sensor); eager predict, fp32. The floor
    reads ``deploy_total_ms_median`` (the kept segments, no mask-AP instance set); ``total`` has that set too."""
    config, n = (INDOORBEV_TINY, 1) if args.dry_run else (INDOORBEV, 20)
    res = last_json_line([os.path.join('tools', 'benchmark.py'), config, '--device', device.type, '--samples', str(n)])
    out = {k: v for k, v in res.items() if k.endswith('_ms_median') or k in ('grid', 'backbone_gflops', 'params_m')}
    out.update(target_ms=100.0, target_key='deploy_total_ms_median', config=os.path.relpath(config, ROOT))
    return out


def semelev_r50_inference(args, device) -> dict:
    """Issue 24: the r50 robot config's inference timed on a GPU (no floor): ``python -m
    bevstack.benchmarks.semelev --part predict`` (4 cameras of random 240 x 320 images; CUDA when present)."""
    config, n = (SEMELEV_TINY, 1) if args.dry_run else (SEMELEV_R50, 20)
    res = last_json_line(['-m', 'bevstack.benchmarks.semelev', config, '--part', 'predict', '--samples', str(n)])
    return dict(predict_ms_median=res['ms_median'], peak_mem_mb=res['peak_mem_mb'], device=res['device'],
                params_m=res['params_m'], img_size=[240, 320], cameras=4, config=os.path.relpath(config, ROOT))


SECTIONS = dict(r50_inference=r50_inference, r50_train_step=r50_train_step, tiny_compile=tiny_compile,
                indoorbev_latency=indoorbev_latency, semelev_r50_inference=semelev_r50_inference, cli=cli)


def main(argv=None) -> int:
    args = parse_args(argv)
    cuda = torch.cuda.is_available() and not args.dry_run
    if not cuda and not args.dry_run:
        print('error: no CUDA device visible to torch; run with --dry-run to check the script on CPU',
              file=sys.stderr)
        return 2
    device = torch.device('cuda' if cuda else 'cpu')
    result = dict(dry_run=args.dry_run, device=torch.cuda.get_device_name(0) if cuda else 'cpu',
                  torch=torch.__version__, cuda=torch.version.cuda)
    start = time.perf_counter()
    for name, fn in SECTIONS.items():
        if name in args.skip:
            result[name] = 'skipped (--skip)'
            continue
        t0 = time.perf_counter()
        try:
            result[name] = fn(args, device)
        except Exception as err:  # one failing section must not hide the others' figures
            result[name] = dict(error=f'{type(err).__name__}: {err}', trace=traceback.format_exc()[-1500:])
        print(f'{name}: {time.perf_counter() - t0:.1f} s', file=sys.stderr, flush=True)
    result['total_s'] = round(time.perf_counter() - start, 1)
    line = json.dumps(result)
    if args.out:
        with open(args.out, 'w') as f:
            f.write(line + '\n')
    print(line)
    return 1 if any(isinstance(v, dict) and 'error' in v for v in result.values()) else 0


if __name__ == '__main__':
    sys.exit(main())
