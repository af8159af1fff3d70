"""Training speed of ppo_continuous.py per head, at the default config (a script, not a test).

    OMP_NUM_THREADS=1 python benchmarks/bench_train.py                  # HalfCheetah-v4, 5 x 2048 steps
    OMP_NUM_THREADS=1 python benchmarks/bench_train.py --iterations 10 --policies gaussian,sa-tgaussian

For each head it runs the real train() for N iterations of 2048 steps and prints its steps/s and the
share of its time spent in the rollout (of which the env's step) and in the update (batched pass, GAE,
10 epochs x 32 minibatches). Each head's training takes turns with a gaussian one, an iteration at a
time (each in a thread of its own, only one running at any moment), so that load from elsewhere on
this shared machine falls on both alike: steps/s is steps over the time inside the trainer's
iterations (rollout + update, as its summary.json reports them), not the wall clock, which includes
the other's turns. This is repeated --repeats times; the ratio to gaussian is the median over
repeats of the ratio within a pair (with its range). In the same run it times two env-only loops with
random actions, the yardsticks: the bare env (gym.make) and the trainer's wrapped vector env
(normalisation wrappers, same-step autoreset), so a reader can see how close the trainer is to
stepping the env alone.
"""

import argparse
import os
import sys
import tempfile
import threading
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
    parser.add_argument("--repeats", type=int, default=3, help="interleaved runs of each head with gaussian")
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

    policies = opts.policies.split(",")
    assert defaults.anneal_lr, "the turns are taken where the trainer sets the annealed learning rate"
    # Each head trains in turns with gaussian alone, a pair at a time: with more heads in the rotation,
    # each head's own code (scipy.special for the truncated heads) would be evicted from the CPU caches
    # by the others' between two of its iterations, which a training that runs alone does not see.
    others = [p for p in policies if p != "gaussian"] or policies
    runs = {p: [] for p in policies}  # policy -> [(steps/s, shares, ratio to gaussian in its pair)]
    real_make_envs, real_adam = pc.make_envs, pc.FlatAdam
    try:
        for _ in range(opts.repeats):
            for policy in others:
                pair = ["gaussian", policy] if "gaussian" in policies and policy != "gaussian" else [policy]
                result = interleaved_run(opts, pair, real_make_envs, real_adam)
                for p in pair:
                    runs[p].append(result[p] + (result[p][0] / result[pair[0]][0],))
    finally:
        pc.make_envs, pc.FlatAdam = real_make_envs, real_adam

    threads = os.environ.get("OMP_NUM_THREADS")
    print(f"\n{opts.env}, default config, {opts.iterations} x {defaults.num_steps} steps per head and run, "
          f"each head taking turns with gaussian an iteration at a time, {opts.repeats} repeats, "
          f"torch threads {defaults.torch_threads}, OMP_NUM_THREADS={threads}")  # fmt: skip
    print(f"env-only loop, bare env (gym.make):          {raw_sps:7.0f} steps/s")
    print(f"env-only loop, trainer's wrapped vector env: {wrapped_sps:7.0f} steps/s\n")
    print("steps/s and shares: each head's median run; vs gaussian: the median over repeats of the ratio")
    print("to the gaussian run it took turns with (with its range)\n")
    print("| head | steps/s | vs gaussian | us/step | rollout | of which env step | update (incl. GAE) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for policy in policies:
        sps, (rollout, env, update), _ = sorted(runs[policy])[len(runs[policy]) // 2]
        ratios = sorted(r[2] for r in runs[policy])
        ratio = f"{float(np.median(ratios)):.2f}x ({ratios[0]:.2f}-{ratios[-1]:.2f})"
        print(
            f"| {policy} | {sps:.0f} | {ratio} | {1e6 / sps:.0f} | {rollout:.0%} | {env:.0%} | {update:.0%} |"
        )


class Turns:
    """Round-robin turns between threads, one PPO iteration each: a thread calls take(name) at the
    start of each of its iterations (which hands the turn on after its first) and leave(name) when done."""

    def __init__(self, names):
        self.active, self.current, self.started = list(names), names[0], set()
        self.cond = threading.Condition()

    def _hand_on(self, name):
        self.current = self.active[(self.active.index(name) + 1) % len(self.active)]
        self.cond.notify_all()

    def take(self, name):
        with self.cond:
            if name in self.started:
                self._hand_on(name)
            self.started.add(name)
            self.cond.wait_for(lambda: self.current == name)

    def leave(self, name):
        with self.cond:
            if self.current == name and len(self.active) > 1:
                self._hand_on(name)
            self.active.remove(name)
            self.cond.notify_all()


def interleaved_run(opts, policies, real_make_envs, real_adam) -> dict:
    """One training per head, taking turns; policy -> (steps/s, (rollout, env, update) shares)."""
    turns = Turns(policies)
    timed = {}  # policy -> its TimedEnvs

    def timed_make_envs(*a, **kw):
        timed[threading.current_thread().name] = TimedEnvs(real_make_envs(*a, **kw))
        return timed[threading.current_thread().name]

    class TurnTakingAdam(real_adam):
        """The trainer sets the annealed rate first thing in each iteration: the turn is taken there."""

        @property
        def lr(self):
            return self._lr

        @lr.setter
        def lr(self, value):
            if hasattr(self, "_lr"):  # not in __init__
                turns.take(threading.current_thread().name)
            self._lr = value

    pc.make_envs, pc.FlatAdam = timed_make_envs, TurnTakingAdam
    summaries = {}
    with tempfile.TemporaryDirectory() as logdir:

        def run(policy):
            try:
                steps = opts.iterations * pc.Args().num_steps
                summaries[policy] = pc.train(
                    pc.Args(env=opts.env, policy=policy, logdir=logdir, total_timesteps=steps)
                )
            finally:
                turns.leave(policy)

        workers = [threading.Thread(target=run, args=(p,), name=p) for p in policies]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
    out = {}
    for policy in policies:
        sec = summaries[policy]["seconds"]
        busy = sec["rollout"] + sec["update"]
        shares = (sec["rollout"] / busy, timed[policy].step_seconds / busy, sec["update"] / busy)
        out[policy] = (summaries[policy]["global_step"] / busy, shares)
    return out


if __name__ == "__main__":
    main()
