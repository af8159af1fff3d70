"""A throwaway head for tests/test_registry.py, with a hyperparameter of its own (`probe_shift`).

register() registers it. Run as a script, this file registers it and then runs the trainer with the
script's arguments, as `python ppo_continuous.py ...` would with the head in policies.py: the trainer's
flags come from the registry when ppo_continuous is imported, so the head is registered first.

    python tests/registry_probe.py --policy registry-probe --probe-shift 0.25 --env ToyTarget-v0
"""

import runpy
import sys
from pathlib import Path
from typing import ClassVar

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from array_ops import ops
from policies import HEADS, GaussianHead, Hyperparameter, register_head

NAME = "registry-probe"


class RegistryProbeHead(GaussianHead):
    """Laplace noise around out + probe_shift, clipped at the env: a GaussianHead subclass with a distribution
    of its own, and no action_std of its own (Head's generic one applies, not the clipped normal's)."""

    label = "RegistryProbe"
    source = "a test's"
    draws = "x ~ Laplace(mu + probe_shift, b), action clip(x, -1, 1)"
    likelihood = "Laplace density of the unclipped x"
    color = "#17becf"
    in_table1 = True
    hyperparameters: ClassVar[dict[str, Hyperparameter]] = {
        "probe_shift": Hyperparameter(0.0, "shift of the probe's location", positive=False)
    }
    noise = "uniform"
    sample_in_float64 = True

    def __init__(self, act_dim, sigma_init=0.5, probe_shift=0.0):
        super().__init__(act_dim, sigma_init)
        self.probe_shift = float(probe_shift)

    def params(self, out, log_std):
        return out + self.probe_shift, ops(out).exp(log_std)

    def transform(self, params, u):
        mu, b = params
        xp = ops(u)
        centred = u - 0.5  # the inverse CDF of the Laplace distribution
        return mu - b * xp.sign(centred) * xp.log1p(-2 * xp.abs(centred))

    def log_prob(self, out, sample):
        mu, b = self.params(out, self.log_std)
        return (-(sample - mu).abs() / b - torch.log(2 * b)).sum(-1)

    def entropy(self, out):
        return (1 + torch.log(2 * self.log_std.exp())).expand_as(out).sum(-1)

    def deterministic(self, out):
        return self.env_action(out + self.probe_shift)


def register():
    register_head(NAME)(RegistryProbeHead)


def unregister():
    del HEADS[NAME]


if __name__ == "__main__":
    register()
    runpy.run_path(str(ROOT / "ppo_continuous.py"), run_name="__main__")
