#!/usr/bin/env bash
# The GPU check (tools/gpu_check.py): ~8 min on one GPU, one JSON line on stdout. `--dry-run`: CPU, seconds.
set -euo pipefail
cd "$(dirname "$0")/.."
exec "${PYTHON:-python}" tools/gpu_check.py "$@"
