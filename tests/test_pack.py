"""--num-seeds S (seed packing): each packed seed is the run a single run of that seed is, to float tolerance;
one run directory per seed; a seed's divergence ends that seed only; the optimizer's rows are independent."""

import contextlib
import csv
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import scipy.stats
import torch
from test_train import ROOT, read_csv, run

import ppo_continuous as pc
from policies import HEADS
from tgppo.runlog import lock_run_dir

DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")
TOY = {"env": "ToyTarget-v0", "num_steps": 256, "num_minibatches": 4, "learning_rate": 1e-3}


def packed(tmp_path, **kw) -> list[dict]:
    with contextlib.redirect_stdout(io.StringIO()):
        return pc.train(pc.Args(logdir=str(tmp_path), **kw))


def rows(path):
    return [{k: v for k, v in r.items() if k != "SPS"} for r in read_csv(path, "updates.csv")]


def assert_rows_close(a, b, rel=1e-4):
    assert len(a) == len(b) > 0
    for x, y in zip(a, b):
        assert x == pytest.approx(y, rel=rel, abs=1e-6)


@pytest.mark.parametrize("policy", ["gaussian", "sa-tgaussian"])
def test_one_seed_is_the_trainer_before_packing(tmp_path, policy):
    # tests/data/make_pre_pack_runs.py ran these on the trainer before --num-seeds existed (19eeda7)
    with open(os.path.join(DATA, "pre_pack_runs.json")) as f:
        ref = json.load(f)[policy]
    s = run(tmp_path, policy=policy, seed=3, num_envs=2, total_timesteps=2048, **TOY)
    assert s["final_return"] == pytest.approx(ref["final_return"], rel=1e-5)
    assert_rows_close(rows(s["path"]), ref["updates"], rel=1e-5)
    assert_rows_close(read_csv(s["path"], "episodes.csv"), ref["episodes"], rel=1e-5)


@pytest.mark.parametrize("policy", list(HEADS))
def test_a_packed_seed_s_first_update_is_its_single_run(tmp_path, policy):
    kw = dict(policy=policy, total_timesteps=256, save_model=True, eval_episodes=1, **TOY)
    summaries = packed(tmp_path / "p", seed=5, num_seeds=2, exp_name="s{seed}", **kw)
    for seed, summary in zip((5, 6), summaries):
        single = run(tmp_path / "1", seed=seed, exp_name=f"s{seed}", **kw)
        assert summary["eval_return"] == pytest.approx(single["eval_return"], rel=1e-4)
        assert_rows_close(rows(tmp_path / "p" / f"s{seed}"), rows(single["path"]))
        mine, theirs = (torch.load(os.path.join(d, f"s{seed}", "agent.cleanrl_model"))
                        for d in (tmp_path / "p", tmp_path / "1"))  # fmt: skip
        assert mine.keys() == theirs.keys()
        for key in mine:  # the parameters after the first update
            torch.testing.assert_close(mine[key], theirs[key], rtol=1e-4, atol=1e-6)
    # and the seeds differ from each other: each has its own streams
    first = [rows(tmp_path / "p" / f"s{seed}")[0]["losses/value_loss"] for seed in (5, 6)]
    assert first[0] != first[1]


def test_packed_and_single_final_returns_do_not_differ(tmp_path):
    seeds = range(1, 7)
    kw = dict(policy="sa-tgaussian", total_timesteps=2048, **TOY)
    together = [s["final_return"] for s in packed(tmp_path / "p", seed=1, num_seeds=len(seeds), **kw)]
    apart = [run(tmp_path / "1", seed=seed, **kw)["final_return"] for seed in seeds]
    assert len(set(apart)) == len(seeds)  # six different runs
    assert scipy.stats.ttest_ind(together, apart, equal_var=False).pvalue > 0.01
    # the same computation to float tolerance, seed by seed
    assert together == pytest.approx(apart, rel=1e-3)


def test_target_kl_stops_each_seed_on_its_own(tmp_path):
    # A tiny target_kl stops every seed within its first epochs, at different epochs per seed and update.
    kw = dict(policy="gaussian", total_timesteps=768, target_kl=2e-4, **TOY)
    packed(tmp_path / "p", seed=5, num_seeds=3, exp_name="s{seed}", **kw)
    for seed in (5, 6, 7):
        single = run(tmp_path / "1", seed=seed, exp_name=f"s{seed}", **kw)
        assert_rows_close(rows(tmp_path / "p" / f"s{seed}"), rows(single["path"]), rel=1e-3)


def test_flat_adam_rows_step_as_independent_optimizers():
    torch.manual_seed(0)
    agents = [pc.Agent(5, HEADS["sa-tgaussian"](3)) for _ in range(3)]
    copies = [pc.Agent(5, HEADS["sa-tgaussian"](3)) for _ in range(3)]
    for a, c in zip(agents, copies):
        c.load_state_dict(a.state_dict())
    packed_opt, opts = pc.FlatAdam(agents, lr=1e-2), [pc.FlatAdam(c, lr=1e-2) for c in copies]
    rng = np.random.default_rng(0)
    for i in range(12):
        x = torch.randn(64, 5) * (1 + 10 * (i % 3 == 0))  # some steps clip, some do not
        rows = None if i % 4 == 0 else np.flatnonzero(rng.random(3) < 0.5)  # every seed, or some
        packed_opt.zero_grad()
        for a, c, opt in zip(agents, copies, opts):
            opt.zero_grad()
            for m in (a, c):
                loss = m.critic(x).pow(2).mean() + m.head.log_prob(m.actor(x), torch.zeros(64, 3)).mean()
                loss.backward()
        packed_opt.clip_grad_norm_(0.5)
        packed_opt.step(rows)
        for row, opt in enumerate(opts):
            opt.clip_grad_norm_(0.5)
            if rows is None or row in rows:
                opt.step()
            # bit for bit: a row that sat out kept its parameters and its state
            assert torch.equal(packed_opt.param[row], opt.param[0]) and packed_opt.steps[row] == opt.steps[0]


def test_a_seed_s_own_shuffle_stream_is_the_global_one():
    np.random.seed(7)
    a, b = np.arange(100), np.arange(100)
    for _ in range(3):
        np.random.shuffle(a)
    mine = np.random.RandomState(7)
    for _ in range(3):
        mine.shuffle(b)
    assert np.array_equal(a, b) and not np.array_equal(a, np.arange(100))


def test_each_seed_gets_a_complete_run_directory(tmp_path):
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        summaries = pc.train(pc.Args(logdir=str(tmp_path), seed=3, num_seeds=3, policy="beta",
                                     total_timesteps=512, **TOY))  # fmt: skip
    progress = printed.getvalue().splitlines()
    assert len(progress) == 2 and all("[beta ToyTarget-v0 3 seeds from 3] step" in line for line in progress)
    assert [s["seed"] for s in summaries] == [3, 4, 5]
    for s in summaries:
        path = tmp_path / s["run_dir"]
        assert f"__{s['seed']}__" in s["run_dir"]  # the default CleanRL-style name, with the seed
        assert s["status"] == "complete" and s["global_step"] == 512
        with open(path / "args.json") as f:
            args = json.load(f)
        assert args["seed"] == s["seed"] and args["num_seeds"] == 3
        assert len(read_csv(path, "updates.csv")) == 2 and read_csv(path, "episodes.csv")
        assert any(n.startswith("events.out.tfevents") for n in os.listdir(path))
        os.close(lock_run_dir(str(path)))  # the trainer let go of its lock
    assert len({s["final_return"] for s in summaries}) == 3


def test_packed_run_names_need_the_seed_placeholder(tmp_path):
    with pytest.raises(pc.ConfigError, match=r"put \{seed\} in --exp-name"):
        packed(tmp_path, num_seeds=2, exp_name="run", total_timesteps=256, **TOY)
    with pytest.raises(pc.ConfigError, match="--track"):
        packed(tmp_path, num_seeds=2, track=True, total_timesteps=256, **TOY)
    assert not os.listdir(tmp_path)


def test_one_seed_diverging_does_not_end_the_others(tmp_path, monkeypatch):
    check = pc.check_finite

    def seed_6_diverges_at_update_2(update, global_step, args, *rest):
        if args.seed == 6 and update == 2:
            raise pc.Diverged("parameters", update, global_step, args)
        check(update, global_step, args, *rest)

    monkeypatch.setattr(pc, "check_finite", seed_6_diverges_at_update_2)
    kw = dict(policy="tgaussian", total_timesteps=1024, **TOY)
    with pytest.raises(pc.Diverged, match="update 2"):
        packed(tmp_path / "p", seed=5, num_seeds=3, exp_name="s{seed}", **kw)
    statuses = {}
    for seed in (5, 6, 7):
        with open(tmp_path / "p" / f"s{seed}" / "summary.json") as f:
            statuses[seed] = json.load(f)
    assert statuses[6]["status"] == "diverged" and statuses[6]["diverged"]["update"] == 2
    assert statuses[6]["global_step"] == 512 and len(read_csv(tmp_path / "p" / "s6", "updates.csv")) == 2
    for seed in (5, 7):
        assert statuses[seed]["status"] == "complete" and statuses[seed]["global_step"] == 1024
    monkeypatch.setattr(pc, "check_finite", check)
    single = run(tmp_path / "1", seed=7, **kw)  # seed 7 went on as if seed 6 had never been there
    assert_rows_close(rows(tmp_path / "p" / "s7"), rows(single["path"]))


def test_an_interrupt_ends_every_seed_interrupted(tmp_path):
    with pytest.raises(KeyboardInterrupt), contextlib.redirect_stdout(io.StringIO()):
        pc.train(pc.Args(logdir=str(tmp_path), exp_name="c{seed}", num_seeds=2,
                         **{**TOY, "env": "TestCrash-v0", "total_timesteps": 1024}))  # fmt: skip
    for seed in (1, 2):
        with open(tmp_path / f"c{seed}" / "summary.json") as f:
            assert json.load(f)["status"] == "interrupted"


def test_the_cli_exits_non_zero_unless_every_seed_completes(tmp_path):
    cli = [sys.executable, os.path.join(ROOT, "ppo_continuous.py"), "--env", "ToyTarget-v0", "--logdir",
           str(tmp_path), "--num-steps", "256", "--num-minibatches", "4", "--total-timesteps", "256",
           "--num-seeds", "2"]  # fmt: skip
    done = subprocess.run([*cli, "--exp-name", "ok{seed}"], check=False, capture_output=True)
    assert done.returncode == 0, done.stderr
    # a learning rate of 1000 blows the toy task's first update up, in both seeds
    bad = subprocess.run([*cli, "--exp-name", "bad{seed}", "--learning-rate", "1e3"], check=False,
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 1 and "diverged" in bad.stderr and "Traceback" not in bad.stderr
    for seed in (1, 2):
        with open(tmp_path / f"bad{seed}" / "summary.json") as f:
            assert json.load(f)["status"] == "diverged"


# Hopper-v4: episodes end when it falls, at different steps per seed, so the normalisation statistics,
# resets and the ends of episodes all take part; a short update (2 epochs of 4 minibatches) keeps it fast.
HOPPER = {
    "env": "Hopper-v4",
    "total_timesteps": 20_480,
    "num_steps": 512,
    "num_minibatches": 4,
    "update_epochs": 2,
}
FIGURES = ["global_step", "final_return", "final_abar", "final_action_std", "episodes"]


def run_files(run_dir):
    """A run's episodes.csv as bytes, and its updates.csv as bytes but for the SPS column."""
    with open(os.path.join(run_dir, "episodes.csv"), "rb") as f:
        episodes = f.read()
    with open(os.path.join(run_dir, "updates.csv")) as f:
        updates = [{k: v for k, v in row.items() if k != "SPS"} for row in csv.DictReader(f)]
    return episodes, updates


def test_a_seeds_numbers_do_not_depend_on_its_pack(tmp_path):
    """Seed 3 alone, third of a pack of five, and as the remainder pack of a sweep (--pack 2 over seeds 1-3
    leaves it alone, with the sweep's command line): the same episodes.csv and updates.csv to the byte over
    40 updates, and the same summary figures. A lone seed steps gymnasium's wrappers and batch-one
    products; a pack steps VectorEnv and batched products (PackedMLP, VectorEnv). (Second of a pair, for
    every head: test_every_heads_lone_seed_is_its_packed_seed.)"""
    from tgppo import sweep

    alone = packed(tmp_path / "alone", seed=3, exp_name="s{seed}", **HOPPER)
    five = packed(tmp_path / "five", seed=1, num_seeds=5, exp_name="s{seed}", **HOPPER)[2]
    spec = sweep.RunSpec("Hopper-v4", "gaussian", 3, 0.5, HOPPER["total_timesteps"],
                         ("--num-steps", "512", "--num-minibatches", "4", "--update-epochs", "2"))  # fmt: skip
    specs = [sweep.replace(spec, seed=s) for s in (1, 2, 3)]
    remainder = sweep.make_packs(specs, 2)[-1]
    assert [s.seed for s in remainder.specs] == [3]
    logdir = tmp_path / "sweep"
    subprocess.run([sys.executable, os.path.join(ROOT, "ppo_continuous.py"), *remainder.trainer_args(logdir)],
                   check=True, capture_output=True)  # fmt: skip
    with open(sweep.run_dir(logdir, spec) / "summary.json") as f:
        swept = json.load(f)
    dirs = [tmp_path / "alone" / "s3", tmp_path / "five" / "s3", sweep.run_dir(logdir, spec)]
    reference = run_files(dirs[0])
    assert reference[0].count(b"\n") > 100  # many episodes: Hopper falls
    for d in dirs[1:]:
        assert run_files(d) == reference, d
    for summary in (five, swept):
        assert {k: summary[k] for k in FIGURES} == {k: alone[k] for k in FIGURES}
    assert [(s["num_seeds"], s["first_seed"]) for s in (alone, five, swept)] == [(1, 3), (5, 1), (1, 3)]


@pytest.mark.parametrize("policy", list(HEADS))
def test_every_heads_lone_seed_is_its_packed_seed(tmp_path, policy):
    """The same for every head, on its first two updates: a head's own ops (log-prob, entropy, their
    gradients) do not depend on the pack either."""
    kw = {
        "policy": policy,
        "env": "Hopper-v4",
        "total_timesteps": 1024,
        "num_steps": 512,
        "num_minibatches": 4,
    }
    packed(tmp_path / "alone", seed=3, exp_name="s{seed}", **kw)
    packed(tmp_path / "pair", seed=2, num_seeds=2, exp_name="s{seed}", **kw)
    assert run_files(tmp_path / "pair" / "s3") == run_files(tmp_path / "alone" / "s3")


def test_batch_one_probe_finds_the_products_that_round_otherwise():
    """The probe that PackedMLP's lone-seed path relies on: it says False only for a shape whose batch-one
    products (forward and backward) equal the first entry of a batch of two on this machine."""
    for n_in, n_out, rows in [(11, 64, 64), (64, 64, 64), (64, 1, 64), (64, 1, 2560), (17, 6, 2048)]:
        for grads in [(False, False), (False, True), (True, True)]:
            differs = pc.batch_one_rounds_otherwise(n_in, n_out, rows, grads)
            x, w, b = torch.randn(2, rows, n_in), torch.randn(2, n_out, n_in), torch.randn(2, 1, n_out)
            lone = pc.PackedMLP.linear(x[:1], w[:1], b[:1])
            if not differs:
                assert torch.equal(lone[0], torch.baddbmm(b[:1], x[:1], w[:1].transpose(1, 2))[0])
            assert torch.equal(lone[0], torch.baddbmm(b, x, w.transpose(1, 2))[0])
            if any(grads):  # and the backward products: the gradients of a lone seed are its packed ones
                g = torch.randn(2, rows, n_out)
                lone_grads = linear_grads(pc.PackedMLP.linear, x[:1], w[:1], b[:1], g[:1], grads)
                pair_grads = linear_grads(
                    lambda x, w, b: torch.baddbmm(b, x, w.transpose(1, 2)), x, w, b, g, grads
                )
                assert all(torch.equal(one[0], two[0]) for one, two in zip(lone_grads, pair_grads))


def linear_grads(linear, x, w, b, g, grads):
    """The gradients of linear(x, w, b) for the upstream gradient g, of the inputs grads asks for."""
    x, w, b = (t.clone().requires_grad_(need) for t, need in zip((x, w, b), (*grads, grads[1])))
    linear(x, w, b).backward(g)
    return [t.grad for t in (x, w, b) if t.grad is not None]


def test_a_lone_seeds_probe_imports_nothing_heavy():
    """The probe's backward is a scalar's: a tensor's backward(gradient) imports torch.fx's symbolic shapes
    and with them sympy, ~1 s of every lone run's first update (a fifth of a two-update benchmark)."""
    code = (
        "import sys, torch, ppo_continuous as pc\n"
        "x = torch.randn(1, 64, 64, requires_grad=True)\n"
        "w, b = torch.randn(1, 1, 64, requires_grad=True), torch.randn(1, 1, 1, requires_grad=True)\n"
        "pc.PackedMLP.linear(x, w, b).sum().backward()\n"
        "print(sorted(m for m in ('sympy', 'torch.fx.experimental.symbolic_shapes') if m in sys.modules))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.strip() == "[]"


def test_a_seed_that_finished_stays_complete_when_a_later_seeds_end_fails(tmp_path, monkeypatch):
    finish = pc.finish_seed

    def failing(args, log, agent, obs_rms):
        if args.seed == 6:
            raise OSError(28, "No space left on device")
        finish(args, log, agent, obs_rms)

    monkeypatch.setattr(pc, "finish_seed", failing)
    with pytest.raises(OSError, match="No space left"):
        packed(tmp_path, seed=5, num_seeds=3, exp_name="s{seed}", total_timesteps=256, **TOY)
    statuses = {}
    for seed in (5, 6, 7):
        with open(tmp_path / f"s{seed}" / "summary.json") as f:
            statuses[seed] = json.load(f)
    assert {s: v["status"] for s, v in statuses.items()} == {5: "complete", 6: "failed", 7: "complete"}
    assert "No space left on device" in statuses[6]["error"]


def test_num_seeds_is_bounded_by_memory(monkeypatch):
    monkeypatch.setattr(pc, "available_memory", lambda: 2**30)
    args = pc.Args(num_seeds=10**9, exp_name="s{seed}")
    with pytest.raises(
        pc.ConfigError, match=r"--num-seeds 1000000000 needs about .* GiB .* use --num-seeds \d+ or fewer"
    ):
        pc.check_args(args)
    fits = int(2**30 // (pc.memory_estimate(args) / args.num_seeds))
    pc.check_args(pc.Args(num_seeds=fits, exp_name="s{seed}"))
    with pytest.raises(pc.ConfigError):
        pc.check_args(pc.Args(num_seeds=fits + 1, exp_name="s{seed}"))
