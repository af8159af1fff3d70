"""A head is one class, registered once: a new one trains, sweeps and plots with no other edit."""

import contextlib
import io
import json
import math

import numpy as np
import pytest
import torch

import ppo_continuous as pc
import sweep
import variants
from array_ops import ops
from plots import make_figures, table1
from policies import HEADS, Head, heads_table, make_head, register_head


class LaplaceHead(Head):
    """Laplace noise around tanh(out), clipped at the env: a throwaway head for this test."""

    label = "Laplace"
    source = "a test's"
    draws = "x ~ Laplace(tanh(out), b), action clip(x, -1, 1)"
    likelihood = "Laplace density of the unclipped x"
    noise = "uniform"
    sample_in_float64 = True

    def params(self, out, log_std):
        xp = ops(out)
        return xp.tanh(out), xp.exp(log_std)

    def transform(self, params, u):
        mu, b = params
        xp = ops(u)
        centred = u - 0.5  # inverse CDF of the Laplace distribution
        return mu - b * xp.sign(centred) * xp.log1p(-2 * xp.abs(centred))

    def env_action(self, sample):
        return sample.clamp(-1.0, 1.0)

    def log_prob(self, out, sample):
        b = self.log_std.exp()
        return (-(sample - torch.tanh(out)).abs() / b - torch.log(2 * b)).sum(-1)

    def entropy(self, out):
        return (1 + torch.log(2 * self.log_std.exp())).expand_as(out).sum(-1)

    def deterministic(self, out):
        return torch.tanh(out)

    def scale(self, out):
        return self.log_std.exp().expand_as(out)

    def action_std(self, out):  # of the unclipped x: a diagnostic
        return (math.sqrt(2) * self.log_std.exp()).expand_as(out)


@pytest.fixture
def laplace():
    register_head("laplace")(LaplaceHead)
    yield "laplace"
    del HEADS["laplace"]


def test_a_registered_head_trains_sweeps_and_plots(laplace, tmp_path, capsys):
    # the head itself, through the same interface as the others
    head = make_head(laplace, 2)
    out = torch.zeros(4000, 2)
    x = head.sample(out)
    assert abs(x.mean().item()) < 0.05 and abs(x.std().item() - math.sqrt(2) * 0.5) < 0.05
    draws = head.numpy_sampler()(out.numpy(), np.random.default_rng(0))
    assert draws.dtype == np.float32 and abs(draws.std() - math.sqrt(2) * 0.5) < 0.05

    # trains, and its run is a run of its own method
    logdir = tmp_path / "runs"
    args = pc.Args(
        env="ToyTarget-v0",
        policy=laplace,
        seed=1,
        total_timesteps=2048,
        num_steps=256,
        num_minibatches=4,
        logdir=str(logdir),
        exp_name="ToyTarget-v0__laplace__s1",
    )
    with contextlib.redirect_stdout(io.StringIO()):
        summary = pc.train(args)
    assert summary["status"] == "complete" and math.isfinite(summary["final_return"])
    assert variants.method_label(summary) == "Laplace" and "laplace" in variants.METHODS

    # a sweep knows it as a method
    assert (
        sweep.main(
            [
                "table1",
                "--policies",
                laplace,
                "--envs",
                "ToyTarget-v0",
                "--seeds",
                "1-2",
                "--logdir",
                str(logdir),
                "--dry-run",
                "--pack",
                "1",
            ]
        )
        == 0
    )  # a command per run
    printed = capsys.readouterr().out
    assert printed.count("--policy laplace") == 2 and "2 runs" in printed

    # and the plots draw it: a Table 1 column and a curve
    out_dir = tmp_path / "plots"
    with contextlib.redirect_stdout(io.StringIO()):
        table1.main([str(logdir), "--out", str(out_dir), "--methods", "Gaussian,Laplace"])
        make_figures.main([str(logdir), "--out", str(out_dir), "--only", "fig7"])
    md = (out_dir / "table1.md").read_text()
    assert "Laplace" in md and f"{summary['final_return']:.4g}"[:4] in md
    assert (out_dir / "fig7_learning_curves.png").stat().st_size > 0
    assert "| `laplace` | Laplace (a test's) |" in heads_table()


def test_readme_lists_every_registered_head():
    """README's table of heads is the registry's (policies.heads_table())."""
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert heads_table() in readme


def test_a_head_needs_a_class_of_its_own():
    with pytest.raises(ValueError, match="already registered"):
        register_head("gaussian")(LaplaceHead)
    with pytest.raises(TypeError, match="Head subclass"):
        register_head("x")(object)
    assert json.dumps(list(HEADS)) == json.dumps(
        ["gaussian", "capg", "beta", "logit", "tgaussian", "sa-tgaussian", "gbounds"]
    )
