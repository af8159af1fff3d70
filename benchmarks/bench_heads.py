"""Micro-benchmark of the policy heads at PPO's shapes, one torch thread.

For each head: log_prob + backward at the minibatch shape (64 x 6), and sampling (actor
output -> stored sample -> env action) at the rollout shape (1 x 6), both with the torch
sample() and with the numpy sampler the trainer calls per step. Median of many
repeats, heads interleaved round-robin so that machine noise hits all of them alike,
printed as a ratio to the gaussian head. The goal (issue 2): tgaussian and sa-tgaussian
within 3x of gaussian at 64 x 6.

    OMP_NUM_THREADS=1 python benchmarks/bench_heads.py [--repeats 2000]
"""

import argparse
import os
import statistics
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from policies import HEADS, make_head


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=10)
    args = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    act = 6
    heads = {n: make_head(n, act) for n in HEADS}
    mb = {n: torch.randn(64, h.n_outputs, requires_grad=True) for n, h in heads.items()}
    mb_sample = {n: heads[n].sample(mb[n].detach()) for n in heads}
    one = {n: torch.randn(1, h.n_outputs) for n, h in heads.items()}
    draws = {n: h.numpy_sampler() for n, h in heads.items()}
    rng = np.random.default_rng(0)

    def lp_backward(n):
        heads[n].log_prob(mb[n], mb_sample[n]).sum().backward()

    @torch.inference_mode()
    def sample(n):
        heads[n].env_action(heads[n].sample(one[n]))

    @torch.inference_mode()
    def numpy_sample(n):  # as ppo_continuous.py's rollout: numpy in, env action out
        heads[n].env_action(torch.from_numpy(draws[n](one[n].numpy(), rng))).numpy()

    kinds = (("lp", lp_backward), ("sample", sample), ("numpy", numpy_sample))
    times = {(n, k): [] for n in heads for k, _ in kinds}
    for _ in range(args.rounds):
        for n in heads:
            for k, fn in kinds:
                for _ in range(50):  # warm-up
                    fn(n)
                t0 = time.perf_counter()
                for _ in range(args.repeats // args.rounds):
                    fn(n)
                times[(n, k)].append((time.perf_counter() - t0) / (args.repeats // args.rounds))
    med = {key: statistics.median(v) * 1e6 for key, v in times.items()}
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, median of {args.rounds} rounds")
    names = {"lp": "log_prob+bwd 64x6", "sample": "sample() 1x6", "numpy": "numpy_sampler 1x6"}
    print(f"{'head':14s}" + "".join(f" {names[k]:>18s} {'ratio':>6s}" for k, _ in kinds))
    for n in heads:
        print(
            f"{n:14s}"
            + "".join(f" {med[(n, k)]:15.1f} us {med[(n, k)] / med[('gaussian', k)]:5.2f}x" for k, _ in kinds)
        )


if __name__ == "__main__":
    main()
