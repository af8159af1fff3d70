"""Recorded once on the trainer before seed packing (commit 19eeda7): tests/test_pack.py compares S = 1 with it."""

import contextlib
import csv
import io
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
import ppo_continuous as pc

TOY = {"total_timesteps": 2048, "num_steps": 256, "num_minibatches": 4, "learning_rate": 1e-3}
out = {}
for policy in ["gaussian", "sa-tgaussian"]:
    with tempfile.TemporaryDirectory() as d:
        with contextlib.redirect_stdout(io.StringIO()):
            s = pc.train(pc.Args(logdir=d, env="ToyTarget-v0", policy=policy, seed=3, num_envs=2, **TOY))
        with open(os.path.join(d, s["run_dir"], "updates.csv")) as f:
            rows = list(csv.DictReader(f))
        with open(os.path.join(d, s["run_dir"], "episodes.csv")) as f:
            eps = list(csv.DictReader(f))
        out[policy] = {
            "final_return": s["final_return"],
            "updates": [{k: float(v) for k, v in r.items() if k != "SPS"} for r in rows],
            "episodes": [{k: float(v) for k, v in r.items()} for r in eps],
        }
with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "pre_pack_runs.json"), "w") as f:
    json.dump(out, f, indent=1)
print({p: v["final_return"] for p, v in out.items()})
