"""Train a model from a config: ``python tools/train.py CONFIG [options]`` (docs/training.md)."""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from bevstack.cli import add_debug_flag, epilog, load_config, run, tool_main  # noqa: E402
from bevstack.engine.build import register_builtins  # noqa: E402
from bevstack.engine import CheckpointError, Runner, init_dist, setup_env  # noqa: E402
from bevstack.engine.dist import destroy_dist, get_rank, is_main_process  # noqa: E402


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description='Train a bevstack model from a config file (docs/training.md).',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=epilog('python tools/train.py configs/quantify/quantify_r18_synthetic_tiny.py --resume auto '
                      '--cfg-options runner.max_iters=100')
        + ', 3 non-finite loss, 130 interrupted (state saved; continue with --resume auto)')
    p.add_argument('config', help='config file (.py), e.g. configs/quantify/quantify_r18_synthetic_tiny.py')
    p.add_argument('--work-dir', help='output folder (default: work_dirs/<config name>)')
    p.add_argument('--resume', nargs='?', const='auto', default=None, metavar='auto|PATH',
                   help="continue from a checkpoint; 'auto' (or no value) picks WORK_DIR/latest.pth")
    p.add_argument('--cfg-options', nargs='+', default=[], metavar='KEY=VALUE',
                   help='override config keys, e.g. optimizer.lr=1e-4 model.bev_h=50')
    p.add_argument('--seed', type=int, default=None, help='random seed (default: config seed or 0)')
    p.add_argument('--deterministic', action='store_true',
                   help='deterministic kernels: a resumed run repeats an uninterrupted one exactly')
    p.add_argument('--amp', action='store_true', help='float16 mixed precision (CUDA only)')
    p.add_argument('--launcher', choices=['none', 'pytorch'], default='none',
                   help="'pytorch' under torchrun for distributed training")
    add_debug_flag(p)
    return p.parse_args(argv)


def resolve_work_dir(args, cfg) -> str:
    name = os.path.splitext(os.path.basename(args.config))[0]
    return os.path.abspath(args.work_dir or cfg.get('work_dir') or os.path.join('work_dirs', name))


def resume_path(arg: str | None, work_dir: str, log) -> str | None:
    if arg is None:
        return None
    if arg == 'auto':
        path = os.path.join(work_dir, 'latest.pth')
        if os.path.isfile(path):
            return path
        log.info(f'--resume auto: no {path} yet; starting from scratch')
        return None
    if not os.path.isfile(arg):
        raise CheckpointError(f'--resume {arg}: no such checkpoint')
    return arg


@tool_main
def main(argv=None) -> int:
    register_builtins()
    args = parse_args(argv)
    cfg = load_config(args.config, args.cfg_options)
    init_dist(args.launcher)
    try:
        work_dir = resolve_work_dir(args, cfg)
        seed = args.seed if args.seed is not None else int(cfg.get('seed', 0) or 0)
        cfg.seed, cfg.work_dir = seed, work_dir
        setup_env(seed, args.deterministic, get_rank())
        if is_main_process():
            os.makedirs(work_dir, exist_ok=True)
            cfg.dump(os.path.join(work_dir, 'config.py'))
        runner = Runner(cfg, work_dir, seed=seed, amp=args.amp)
        path = resume_path(args.resume, work_dir, runner.log)
        if path:
            runner.resume(path)
        runner.train()
        return 0
    finally:
        destroy_dist()


if __name__ == '__main__':
    run(main)
