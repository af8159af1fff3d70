"""Training speed of ppo_continuous.py per head, at the default config (a script, not a test).

    OMP_NUM_THREADS=1 python benchmarks/bench_train.py                  # HalfCheetah-v4, 5 x 2048 steps
    OMP_NUM_THREADS=1 python benchmarks/bench_train.py --iterations 10 --policies gaussian,sa-tgaussian

For each head it runs the real train() for N iterations of 2048 steps (--repeats rounds over the heads,
taken in turns) and prints the trainer's steps/s (global_step over the time since the first reset, as
CleanRL's SPS) and the share of that time spent in the rollout (of which the env's step), and in the
update (batched pass, GAE, 10 epochs x 32 minibatches). In the same run it times two env-only loops
with random actions, the yardsticks: the bare env (gym.make) and the trainer's wrapped vector env
(normalisation wrappers, same-step autoreset), so a reader can see how close the trainer is to
stepping the env alone.
"""

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import envs as envlib
import ppo_continuous as pc
from policies import HEADS


def env_loop_sps(env, steps: int, action_shape, vector: bool) -> float:
    """Steps/s of env with uniform random actions in [-1, 1], drawn beforehand so only the env is timed."""
    actions = np.random.default_rng(0).uniform(-1, 1, (steps,) + action_shape).astype(np.float32)
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if not vector and (terminated or truncated):
            env.reset()
    return steps / (time.perf_counter() - start)


class TimedEnvs:
    """Wraps the trainer's vector env and adds up the time spent in step()."""

    def __init__(self, envs):
        self.envs, self.step_seconds = envs, 0.0

    def step(self, actions):
        start = time.perf_counter()
        result = self.envs.step(actions)
        self.step_seconds += time.perf_counter() - start
        return result

    def __getattr__(self, name):
        return getattr(self.envs, name)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="HalfCheetah-v4")
    parser.add_argument("--iterations", type=int, default=5, help="PPO iterations of num_steps (>= 5)")
    parser.add_argument("--policies", default=",".join(HEADS), help="comma-separated heads")
    parser.add_argument("--env-steps", type=int, default=10_000, help="steps of each env-only loop")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of runs over the heads")
    opts = parser.parse_args()
    if os.environ.get("OMP_NUM_THREADS") != "1":
        print("note: run with OMP_NUM_THREADS=1 for the figures the README quotes", file=sys.stderr)

    defaults = pc.Args()
    raw = envlib.make_raw_env(opts.env)
    raw_sps = env_loop_sps(raw, opts.env_steps, raw.action_space.shape, vector=False)
    raw.close()
    envs = envlib.make_envs(opts.env, 1, defaults.gamma)
    wrapped_sps = env_loop_sps(envs, opts.env_steps, (1,) + envs.single_action_space.shape, vector=True)
    envs.close()

    made = []
    real_make_envs = pc.make_envs  # the trainer's own reference (it imports the name from envs)

    def timed_make_envs(*a, **kw):
        made.append(TimedEnvs(real_make_envs(*a, **kw)))
        return made[-1]

    pc.make_envs = timed_make_envs
    policies = opts.policies.split(",")
    runs = {policy: [] for policy in policies}  # policy -> [(sps, shares)] per round
    with tempfile.TemporaryDirectory() as logdir:
        for round_ in range(opts.repeats):
            # Round robin, in alternating order, so that load from elsewhere (this machine is shared)
            # hits every head alike; the ratios below are taken within a round.
            for policy in policies if round_ % 2 == 0 else policies[::-1]:
                steps = opts.iterations * defaults.num_steps
                summary = pc.train(pc.Args(env=opts.env, policy=policy, logdir=logdir, total_timesteps=steps))
                # The trainer's clock (from the first reset), as CleanRL's SPS.
                train_seconds = summary["global_step"] / summary["sps"]
                sec = summary["seconds"]
                shares = [x / train_seconds for x in (sec["rollout"], made[-1].step_seconds, sec["update"])]
                runs[policy].append((summary["sps"], shares))
    pc.make_envs = real_make_envs

    threads = os.environ.get("OMP_NUM_THREADS")
    print(f"\n{opts.env}, default config, {opts.iterations} x {defaults.num_steps} steps per run, "
          f"{opts.repeats} rounds over the heads, "
          f"torch threads {defaults.torch_threads}, OMP_NUM_THREADS={threads}")  # fmt: skip
    print(f"env-only loop, bare env (gym.make):          {raw_sps:7.0f} steps/s")
    print(f"env-only loop, trainer's wrapped vector env: {wrapped_sps:7.0f} steps/s\n")
    print("steps/s and shares: the median round of each head; vs gaussian: the median over rounds of the")
    print("ratio within a round (with its range)\n")
    print("| head | steps/s | vs gaussian | us/step | rollout | of which env step | update (incl. GAE) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for policy in policies:
        sps, (rollout, env, update) = sorted(runs[policy])[len(runs[policy]) // 2]
        ratio = "-"
        if "gaussian" in runs:
            ratios = sorted(a[0] / b[0] for a, b in zip(runs[policy], runs["gaussian"]))
            ratio = f"{float(np.median(ratios)):.2f}x ({ratios[0]:.2f}-{ratios[-1]:.2f})"
        print(f"| {policy} | {sps} | {ratio} | {1e6 / sps:.0f} | {rollout:.0%} | {env:.0%} | {update:.0%} |")

if __name__ == "__main__":
    main()
