"""Aggregate training speed of seed packing (--num-seeds S) at the default config (a script, not a test).

    OMP_NUM_THREADS=1 python benchmarks/bench_pack.py                      # HalfCheetah-v4, both backends
    OMP_NUM_THREADS=1 python benchmarks/bench_pack.py --seeds 1,8 --backends gym --repeats 1

For each env backend, S and head it runs the real train() with --num-seeds S for N iterations of 2048 steps
a seed and takes the aggregate steps/s: all seeds' steps over the time inside the trainer's iterations
(rollout + update, as summary.json reports them). The runs alternate (heads within an S, S within a
repeat), so that load from elsewhere on this shared machine falls on all alike; each figure is the median
over repeats, and the ratios to S = 1 are medians of the ratios within a repeat. In the same run it times
the env-only floor per S: the vector env a packed run of S seeds steps (make_envs's, S envs) with random
actions, per backend, in env steps/s.
"""

import argparse
import contextlib
import io
import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench_train import env_loop_sps

import envs as envlib
import ppo_continuous as pc


def packed_sps(env, policy, seeds, backend, iterations) -> float:
    """Aggregate steps/s of one packed training."""
    with tempfile.TemporaryDirectory() as logdir, contextlib.redirect_stdout(io.StringIO()):
        args = pc.Args(env=env, policy=policy, num_seeds=seeds, env_backend=backend, logdir=logdir,
                       total_timesteps=iterations * pc.Args().num_steps)  # fmt: skip
        summaries = pc.train(args)
    summaries = summaries if isinstance(summaries, list) else [summaries]
    busy = summaries[0]["seconds"]["rollout"] + summaries[0]["seconds"]["update"]  # the seeds' common time
    return sum(s["global_step"] for s in summaries) / busy


def env_floor(env, seeds, gamma, backend, steps) -> float:
    """Env steps/s of the vector env a packed run of `seeds` seeds steps (one env each)."""
    envs = envlib.make_envs(env, seeds, gamma, backend)
    try:
        shape = (seeds,) + envs.single_action_space.shape
        return seeds * env_loop_sps(envs, max(steps // seeds, 200), shape, vector=True)
    finally:
        envs.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="HalfCheetah-v4")
    parser.add_argument("--seeds", default="1,2,4,8,16", help="comma-separated S")
    parser.add_argument("--policies", default="gaussian,sa-tgaussian", help="comma-separated heads")
    parser.add_argument("--backends", default="gym,envpool", help="comma-separated env backends")
    parser.add_argument("--iterations", type=int, default=3, help="PPO iterations of 2048 steps a seed")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--env-steps", type=int, default=10_000, help="steps of the env-only loop")
    opts = parser.parse_args()
    if os.environ.get("OMP_NUM_THREADS") != "1":
        print("note: run with OMP_NUM_THREADS=1 for the figures the README quotes", file=sys.stderr)
    seeds, policies = [int(s) for s in opts.seeds.split(",")], opts.policies.split(",")
    gamma = pc.Args().gamma

    for backend in opts.backends.split(","):
        try:
            floor = {s: env_floor(opts.env, s, gamma, backend, opts.env_steps) for s in seeds}
        except pc.ConfigError as e:
            print(f"\n{backend}: skipped ({e})")
            continue
        runs = {(p, s): [] for p in policies for s in seeds}
        for _ in range(opts.repeats):
            for s in seeds:
                for p in policies:
                    runs[p, s].append(packed_sps(opts.env, p, s, backend, opts.iterations))
                    print(f"  {backend} {p} S={s}: {runs[p, s][-1]:.0f} steps/s", file=sys.stderr, flush=True)
        print(
            f"\n{opts.env}, default config, env backend {backend}, {opts.iterations} x 2048 steps a seed, "
            f"{opts.repeats} repeats, alternating; OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}"
        )
        print("env-only floor (the packed run's vector env, random actions), steps/s: "
              + ", ".join(f"S = {s}: {floor[s]:.0f}" for s in seeds) + "\n")  # fmt: skip
        top = 8 if 8 in seeds else seeds[-1]  # the S the goal is stated at
        print("| head | " + " | ".join(f"S = {s}" for s in seeds)
              + f" | S = {top} vs S = {seeds[0]} | us/step at S = {top} |")  # fmt: skip
        print("|---|" + "---:|" * (len(seeds) + 2))
        for p in policies:
            cells = [f"{np.median(runs[p, s]):.0f}" for s in seeds]
            ratio = np.median([b / a for a, b in zip(runs[p, seeds[0]], runs[p, top])])
            us = 1e6 / np.median(runs[p, top])
            print(
                f"| {p} | "
                + " | ".join(cells)
                + f" | {ratio:.2f}x | {us:.0f} (floor {1e6 / floor[top]:.0f}) |"
            )
        if len(policies) > 1:
            for s in seeds:
                ratio = np.median([b / a for a, b in zip(runs[policies[0], s], runs[policies[1], s])])
                print(f"{policies[1]} vs {policies[0]} at S = {s}: {ratio:.2f}x")


if __name__ == "__main__":
    main()
