#!/usr/bin/env bash
# Run a preset of the paper's experiments; all logic is in sweep.py (see --help).
#   bash run_sweep.sh table1 -j 2
#   bash run_sweep.sh table1 --backend ray --address HEAD:6379 --logdir /shared/runs   # on a Ray cluster
#   PYTHON=/path/to/venv/bin/python bash run_sweep.sh highdim --dry-run
set -euo pipefail
# exec: the sweep gets Ctrl-C directly and stops its runs itself.
exec "${PYTHON:-python}" "$(dirname "$0")/sweep.py" "$@"
