"""Stands in for ppo_continuous.py in the sweep tests: takes the same flags, writes a
complete run in a blink. FAKE_FAIL_SEEDS="2,3" makes those seeds exit 1 after writing
an interrupted summary; FAKE_SLEEP=N sleeps N s first and, if SIGINT arrives, writes
an interrupted summary and exits 130, as the real trainer does on Ctrl-C."""

import argparse
import os
import signal
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from synthetic_runs import write_run

p = argparse.ArgumentParser()
for flag in ["--env", "--policy", "--logdir", "--exp-name"]:
    p.add_argument(flag)
for flag in ["--seed", "--total-timesteps"]:
    p.add_argument(flag, type=int)
for flag in ["--sigma-init", "--k", "--d-min", "--ent-coef"]:
    p.add_argument(flag, type=float)
a, _ = p.parse_known_args()
run = Path(a.logdir) / a.exp_name
FIELDS = ["env", "policy", "seed", "sigma_init", "k", "d_min", "ent_coef", "total_timesteps"]
kw = {k: getattr(a, k) for k in FIELDS}


def interrupted(*_):
    write_run(run, status="interrupted", **kw)
    sys.exit(130)


signal.signal(signal.SIGINT, interrupted)
print("fake trainer", a.exp_name, "OMP_NUM_THREADS =", os.environ.get("OMP_NUM_THREADS"), flush=True)
time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
if str(a.seed) in os.environ.get("FAKE_FAIL_SEEDS", "").split(","):
    write_run(run, status="interrupted", **kw)
    print("fake failure", file=sys.stderr)
    sys.exit(1)
write_run(run, **kw)
