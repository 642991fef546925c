"""What every ``tools/demo.py --task`` demo shares: its folders, the floor checks' lines, metrics.json
and demo_summary.json, the closing printout."""
from __future__ import annotations

import json
import os
from typing import Dict, Iterable, List, Sequence, Tuple


def demo_dirs(root: str, work_dir: str) -> Tuple[str, str, str]:
    """(work folder, its world folder, the demo log), the work folder made."""
    work = os.path.join(root, work_dir)
    os.makedirs(work, exist_ok=True)
    return work, os.path.join(work, 'world'), os.path.join(work, 'demo_log.txt')


def make_world(run, py: str, world: str, log: str, world_args: Sequence[str], times: Dict[str, float]) -> None:
    """``tools/create_data.py synthetic`` into ``world`` unless it already holds a v1.0-mini world."""
    if not os.path.isdir(os.path.join(world, 'v1.0-mini')):
        times['create_data'] = run([py, 'tools/create_data.py', 'synthetic', '--out', world, '--version', 'v1.0-mini']
                                   + list(world_args), log)


def train_then_test(run, py: str, work: str, log: str, config: str, opts: Sequence[str],
                    times: Dict[str, float]) -> Tuple[str, str, str]:
    """``tools/train.py`` (resumable) then ``tools/test.py --split test``: (checkpoint, trained config, test folder)."""
    times['train'] = run([py, 'tools/train.py', config, '--work-dir', work, '--resume', 'auto'] + list(opts), log)
    ckpt, trained_cfg = os.path.join(work, 'latest.pth'), os.path.join(work, 'config.py')
    test_dir = os.path.join(work, 'test')
    times['test'] = run([py, 'tools/test.py', trained_cfg, ckpt, '--work-dir', test_dir, '--split', 'test'], log)
    return ckpt, trained_cfg, test_dir


def judge(checks: Iterable[tuple], width: int = 38) -> Tuple[List[str], bool]:
    """``(name, value, bar text, test)`` rows -> verdict lines and whether every test passed (None fails)."""
    lines, ok = [], True
    for name, value, bar, test in checks:
        good = value is not None and test(value)
        ok &= good
        shown = 'n/a' if value is None else f'{value:.4f}'
        lines.append(f'  {name:{width}s} {shown:>8}  ({bar})  {"ok" if good else "NOT MET"}')
    return lines, ok


def read_metrics(test_dir: str) -> Dict[str, float]:
    """tools/test.py's flat metrics.json, the null (non-finite) values left out."""
    with open(os.path.join(test_dir, 'metrics.json')) as f:
        return {k: v for k, v in json.load(f).items() if v is not None}


def finish(task: str, work: str, minutes: float, times: Dict[str, float], metrics: Dict[str, float],
           keys: Sequence[str], lines: List[str], ok: bool, question: str, outputs: str) -> int:
    """Write demo_summary.json, print the verdict; the exit code (0 only when every floor is met)."""
    with open(os.path.join(work, 'demo_summary.json'), 'w') as f:
        json.dump(dict(minutes=minutes, steps_s=times, metrics={k: metrics.get(k) for k in keys}, floors_met=ok),
                  f, indent=2)
    print(f'\ndemo --task {task}: {minutes:.1f} min ({", ".join(f"{k} {v / 60:.1f}" for k, v in times.items())})')
    print(f'{question}\n' + '\n'.join(lines))
    print(f'outputs: {work} ({outputs})')
    return 0 if ok else 1
