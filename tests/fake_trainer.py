"""Stands in for ppo_continuous.py in the sweep tests: takes the same flags, locks its run directory as
the trainer does, and writes a complete run in a blink. Environment switches, each a list of seeds:
FAKE_FAIL_SEEDS="2,3" exits 1 after writing a failed summary, as the trainer on an error;
FAKE_DIVERGE_SEEDS writes a diverged summary and exits 1, as the trainer on a non-finite update;
FAKE_SIGTERM_SEEDS sends itself SIGTERM, as a scheduler would. FAKE_SLEEP=N sleeps N s first.
SIGINT and SIGTERM write an interrupted summary
and exit 128 + the signal, as the real trainer does."""

import argparse
import os
import signal
import sys
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parent), str(Path(__file__).resolve().parents[1])]
from synthetic_runs import write_run

from variants import lock_run_dir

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


def switched(name: str) -> bool:
    return str(a.seed) in os.environ.get(name, "").split(",")


def interrupted(signum, frame):
    for s in (signal.SIGINT, signal.SIGTERM):  # one summary, even if a second signal follows
        signal.signal(s, signal.SIG_IGN)
    write_run(run, status="interrupted", signal=signal.Signals(signum).name, **kw)
    sys.exit(128 + signum)


run.mkdir(parents=True, exist_ok=True)
lock = lock_run_dir(run)  # held until exit
signal.signal(signal.SIGINT, interrupted)
signal.signal(signal.SIGTERM, interrupted)
threads = os.environ.get("OMP_NUM_THREADS")
print("fake trainer", a.exp_name, "pid", os.getpid(), "OMP_NUM_THREADS =", threads, flush=True)
time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
if switched("FAKE_SIGTERM_SEEDS"):
    os.kill(os.getpid(), signal.SIGTERM)
if switched("FAKE_FAIL_SEEDS"):
    write_run(run, status="failed", error="RuntimeError: fake failure", **kw)
    print("fake failure", file=sys.stderr)
    sys.exit(1)
if switched("FAKE_DIVERGE_SEEDS"):
    where = {"quantity": "parameters", "update": 3, "global_step": 96}
    write_run(run, status="diverged", diverged=where, **kw)
    sys.exit("error: training diverged at update 3 (step 96): non-finite parameters")
write_run(run, **kw)
