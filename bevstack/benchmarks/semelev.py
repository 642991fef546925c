"""Sparse (coarse / fine) against dense BEV sampling for two semantic-elevation configs (issue 24
section 6): view-transform (sampling + feature pulling, as in training), training-step and
inference (``val_mode``: dense in both by default) latency and peak memory, each config and part in a
fresh subprocess, alternated over `--rounds`.  One implementation behind both commands:

    python tools/benchmark.py CONFIG --compare CONFIG_DENSE [--rounds 3] [--samples 3] [--img-size 240 320]
    python tools/benchmark_parts.py semelev CONFIG --compare CONFIG_DENSE [--rounds 3] [--samples 3]
        [--img-size 240 320] [--threads 2]

Peak memory is the growth of the process's max RSS over the measured part on CPU (CUDA:
max_memory_allocated over the part).  Inputs are random (images, GT) on the seed's 4-camera rig."""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
import torch

PARTS = ('view', 'train', 'predict')


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def robot_batch(hw, bev_size, n_classes: int = 5) -> dict:
    from bevstack.datasets.synthetic.core.rig import robot_rig
    from bevstack.geometry import camera_ego2img
    h, w = hw
    rig = robot_rig((w, h))
    ego2img = np.stack([camera_ego2img(c['intrinsic'], c['cam2ego']) for c in rig.values()])
    g = torch.Generator().manual_seed(0)
    return dict(img=torch.randn(1, len(rig), 3, h, w, generator=g), ego2img=torch.tensor(ego2img, dtype=torch.float32)[None],
                metas=[dict(sample_token='benchmark', img_shape=(h, w), in_train=True)],
                gt_sem=torch.randint(0, n_classes, (1, *bev_size), generator=g),
                gt_elev=torch.rand(1, *bev_size, generator=g) * 2 - 1)


def _build(config: str):
    import bevstack.models  # noqa: F401
    from bevstack.config import Config
    from bevstack.registry import DETECTORS
    cfg = Config.fromfile(config).to_dict()
    return DETECTORS.build(cfg['model'])


def _view_step(model, feats, batch):
    """Sampling and pulling of one training step, forward and backward: sparse = the coarse cells
    without gradients (they pick the anchors; random scores here), then coarse + fine cells; dense =
    every cell once."""
    s, hw = model.sampler, batch['metas'][0]['img_shape']
    cells = s.coarse(1, device=feats.device, training=True)
    if s.coarse_mode != 'dense':
        with torch.no_grad():
            model.pulling(feats, batch['ego2img'], hw, cells)
        cells = torch.cat([cells, s.fine(torch.rand(cells.shape, device=feats.device), cells)], 1)
    bev, _ = model.pulling(feats, batch['ego2img'], hw, cells)
    bev.sum().backward()


def measure_part(config: str, part: str, hw, samples: int) -> dict:
    model = _build(config).train()
    batch = robot_batch(hw, model.sampler.bev_size)
    cuda = torch.cuda.is_available()
    if cuda:
        model, batch = model.cuda(), {k: v.cuda() if torch.is_tensor(v) else v for k, v in batch.items()}
    if part == 'view':
        with torch.no_grad():
            feats = model.image_features(batch).detach()
        feats.requires_grad_(True)
        step = lambda: _view_step(model, feats, batch)  # noqa: E731
    elif part == 'predict':
        model.eval()

        def step():
            with torch.no_grad():
                model(batch, mode='predict')
    else:
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

        def step():
            opt.zero_grad()
            losses = model(batch, mode='loss')
            sum(v for k, v in losses.items() if 'loss' in k).backward()
            opt.step()
    base = torch.cuda.memory_allocated() / 2 ** 20 if cuda else _rss_mb()  # before the first step: its peak counts
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    step()  # warm-up (allocator, lazy init), not timed
    times = []
    for _ in range(samples):
        t0 = time.perf_counter()
        step()
        if cuda:
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t0) * 1000)
    peak = (torch.cuda.max_memory_allocated() / 2 ** 20 if cuda else _rss_mb()) - base
    return dict(ms_median=round(statistics.median(times), 2), peak_mem_mb=round(max(peak, 0.0), 1),
                device='cuda' if cuda else 'cpu', threads=torch.get_num_threads(),
                params_m=round(sum(p.numel() for p in model.parameters()) / 1e6, 3))


def _run(config, part, args) -> dict:
    cmd = [sys.executable, '-m', 'bevstack.benchmarks.semelev', '--part', part, config,
           '--samples', str(args.samples), '--img-size', *map(str, args.img_size)]
    if args.threads:
        cmd += ['--threads', str(args.threads)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f'semelev benchmark of {config} ({part}) failed:\n{proc.stderr[-3000:]}')
    return json.loads(proc.stdout.strip().splitlines()[-1])


def compare(args) -> dict:
    runs = {c: {p: [] for p in PARTS} for c in (args.config, args.compare)}
    for r in range(args.rounds):
        for config in runs:
            for part in PARTS:
                runs[config][part].append(_run(config, part, args))
            print(f'round {r + 1}/{args.rounds} {config}: ' + ', '.join(
                f'{p} {runs[config][p][-1]["ms_median"]} ms' for p in PARTS), flush=True)
    out = {}
    for config, parts in runs.items():
        view, train, pred = parts['view'], parts['train'], parts['predict']
        latency = statistics.median(x['ms_median'] for x in pred)
        out[config] = dict(view_transform_ms_median=statistics.median(x['ms_median'] for x in view),
                           view_transform_peak_mem_mb=max(x['peak_mem_mb'] for x in view),
                           train_step_ms_median=statistics.median(x['ms_median'] for x in train),
                           train_peak_mem_mb=max(x['peak_mem_mb'] for x in train),
                           latency_ms_median=latency, fps=round(1000 / latency, 3),
                           peak_mem_mb=max(x['peak_mem_mb'] for x in pred), params_m=view[0]['params_m'],
                           device=view[0]['device'], threads=view[0]['threads'])
    a, b = out[args.config], out[args.compare]
    keys = ('view_transform_ms_median', 'view_transform_peak_mem_mb', 'train_step_ms_median', 'train_peak_mem_mb',
            'latency_ms_median', 'peak_mem_mb', 'params_m')
    ratios = {k: round(a[k] / b[k], 4) for k in keys if b[k]}
    return dict(config=args.config, compare=args.compare, results=out, ratios=ratios,
                ratio_definition=f'{args.config} / {args.compare}', img_size=list(args.img_size), rounds=args.rounds)


def is_coarse_fine_config(config: str) -> bool:
    """Whether ``config``'s model is a CoarseFineBEVDetector (tools/benchmark.py hands it to ``compare``)."""
    from bevstack.config import Config
    return (Config.fromfile(config).to_dict().get('model') or {}).get('type') == 'CoarseFineBEVDetector'


def flat_result(result: dict) -> dict:
    """``compare``'s result in tools/benchmark.py's shape: this config's keys at the top, the twin's
    under ``compare``, plus ``ratios``."""
    main, other = result['results'][result['config']], result['results'][result['compare']]
    return dict(main, config=result['config'], compare=dict(other, config=result['compare']), ratios=result['ratios'],
                ratio_definition=result['ratio_definition'], input=f"random input {result['img_size']} x 4 cams",
                rounds=result['rounds'], parts=list(PARTS))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('config')
    p.add_argument('--compare', help='the dense twin')
    p.add_argument('--part', choices=PARTS, help=argparse.SUPPRESS)  # one measurement (subprocess)
    p.add_argument('--rounds', type=int, default=3)
    p.add_argument('--samples', type=int, default=3, help='timed steps per subprocess (median)')
    p.add_argument('--img-size', type=int, nargs=2, default=(240, 320), metavar=('H', 'W'))
    p.add_argument('--threads', type=int, default=None)
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.part:
        print(json.dumps(measure_part(args.config, args.part, tuple(args.img_size), args.samples)))
        return 0
    if not args.compare:
        raise SystemExit('semelev benchmark: pass --compare CONFIG_DENSE (the twin the ratios are taken against)')
    result = compare(args)
    for config, res in result['results'].items():
        print(f'{config}: {res}')
    print(f'ratios ({result["ratio_definition"]}): {result["ratios"]}')
    print(json.dumps(result))
    return 0


if __name__ == '__main__':
    sys.exit(main())
