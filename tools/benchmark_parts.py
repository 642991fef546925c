"""Benchmarks of single parts (the measurement code lives in ``bevstack/benchmarks/``).

    python tools/benchmark_parts.py attention [--tokens 40000] [--encoder] [--latency] ...
    python tools/benchmark_parts.py temporal [--frames 6] [--rounds 6] [--threads 1] [--parts] ...
    python tools/benchmark_parts.py raycast [--size 352 192]
    python tools/benchmark_parts.py semelev CONFIG --compare CONFIG_DENSE [--rounds 3] [--img-size 240 320]

``attention``: Quantify vs standard attention FLOPs (meta device) and latency;
``temporal``: streaming per-frame latency of the temporal tiny config against its single-frame
twin, frame by frame alternated; ``raycast``: the synthetic world's camera ray casters; ``semelev``: sparse vs dense view transform and training step (issue 24);
``drivable_rejection`` / ``drivable_appearance``: the rejection's gain under a texture oracle and
the colour gap of the non-drivable patches to the road beside them (issue 25); ``indoorbev_insert``:
the IndoorBEV train pipeline's cost with and without ObjectInsert (issue 26).
``python tools/benchmark_parts.py NAME --help`` lists a benchmark's options.
"""
from __future__ import annotations

import importlib
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

PARTS = {'attention': 'bevstack.benchmarks.attention', 'temporal': 'bevstack.benchmarks.temporal_stream',
         'raycast': 'bevstack.benchmarks.raycast', 'semelev': 'bevstack.benchmarks.semelev',
         'drivable_rejection': 'bevstack.benchmarks.drivable_rejection',
         'drivable_appearance': 'bevstack.benchmarks.drivable_appearance',
         'indoorbev_insert': 'bevstack.benchmarks.indoorbev_insert'}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] not in PARTS:
        got = repr(argv[0]) if argv else 'nothing'
        sys.exit(f'{__doc__}\nbenchmark_parts: the first argument names the benchmark, one of '
                 f'{", ".join(PARTS)}; got {got}')
    return importlib.import_module(PARTS[argv[0]]).main(argv[1:])


if __name__ == '__main__':
    main()
