"""Seconds per training iteration (forward + backward + the config's optimizer step) of a config, and of a variant.

    python tools/benchmark_train_step.py CONFIG [--variant KEY=VALUE ...] [--iters 6] [--rounds 2]
                                         [--threads N] [--cfg-options KEY=VALUE ...]

One batch of ``data.samples_per_gpu`` samples from the config's train set is reused; the base
model and the variant (the same config with ``--variant`` overrides, e.g.
``model.img_precision=fp32``) alternate ``--rounds`` times in one process, so both see the same
machine load. The last printed line is JSON: per-variant median seconds per iteration and the ratio
variant / base. The first iteration of every round is warm-up.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import bevstack.datasets  # noqa: E402,F401
import bevstack.models  # noqa: E402,F401
from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402
from bevstack.datasets.collate import collate  # noqa: E402
from bevstack.engine.optim import build_optimizer  # noqa: E402
from bevstack.registry import DATASETS, MODELS  # noqa: E402


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=epilog('python tools/benchmark_train_step.py configs/quantify/quantify_r18_synthetic_tiny.py '
                                              '--variant model.img_precision=fp32 --threads 1'))
    p.add_argument('config', help='config file (.py) whose train set and model are timed')
    p.add_argument('--variant', nargs='+', default=[], metavar='KEY=VALUE',
                   help='overrides that make the compared variant, e.g. model.img_precision=fp32')
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE', help='overrides of both')
    p.add_argument('--iters', type=int, default=6, help='timed iterations per round (after one warm-up)')
    p.add_argument('--rounds', type=int, default=2, help='alternating rounds of base and variant')
    p.add_argument('--threads', type=int, default=None, help='torch.set_num_threads (default: torch\'s)')
    add_debug_flag(p)
    return p.parse_args(argv)


def _full_cfg(path: str, options) -> dict:
    return load_config(path, options).to_dict()


def time_iters(model, batch: dict, iters: int, optimizer_cfg: dict | None = None) -> list:
    """Wall seconds of ``iters + 1`` full training steps (the config's optimizer); the first (warm-up)
    is dropped."""
    opt = build_optimizer(model, optimizer_cfg or dict(type='AdamW', lr=1e-4))
    model.train()
    times = []
    for _ in range(iters + 1):
        start = time.perf_counter()
        losses = model(dict(batch), mode='loss')
        total = sum(v for k, v in losses.items() if 'loss' in k)
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        times.append(time.perf_counter() - start)
    return times[1:]


@tool_main
def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    base = _full_cfg(args.config, args.cfg_options)
    variants = {'base': base, 'variant': _full_cfg(args.config, args.cfg_options + args.variant)}
    dataset = DATASETS.build(base['data']['train'])
    batch = getattr(dataset, 'collate_fn', collate)([dataset[i] for i in range(base['data'].get('samples_per_gpu', 1))])
    times = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, cfg in variants.items():
            torch.manual_seed(0)
            times[name] += time_iters(MODELS.build(cfg['model']), batch, args.iters, cfg.get('optimizer'))
    med = {name: statistics.median(t) for name, t in times.items()}
    result = dict(config=args.config, variant=args.variant, threads=torch.get_num_threads(),
                  batch=len(batch.get('metas', [])) or None, iters_timed=len(times['base']),
                  s_per_iter_median={k: round(v, 4) for k, v in med.items()},
                  s_per_iter_all={k: [round(x, 3) for x in v] for k, v in times.items()},
                  ratio_variant_over_base=round(med['variant'] / med['base'], 4))
    print(json.dumps(result))
    return result


if __name__ == '__main__':
    run(main)
