"""PPO for bounded continuous control with a choice of policy head (the paper's Experimental Setup).

A faithful port of CleanRL's `ppo_continuous_action.py` (the paper's PPO), with two differences, both
the paper's: the initial scale is `--sigma-init` 0.5 (CleanRL: 1.0), and every task's actions are
rescaled to [-1, 1]. The policy head (policies.py) turns the actor's output into a distribution; the
loop never asks which head it holds; the environments (wrappers, vector envs) are in tgppo/envs.py. Each
run leaves its record (TensorBoard events, episodes.csv, updates.csv, summary.json) in a directory of its
own under `--logdir`, written by tgppo/runlog.py, which documents it.

    python ppo_continuous.py --policy sa-tgaussian --env HalfCheetah-v4
    python ppo_continuous.py --help

Speed without changing the algorithm (same hyperparameters, same gradient steps, the same arithmetic
where the tests compare it bit for bit): one torch thread; the per-step path is only the actor's forward
(in numpy) and the head's sample, because the parameters do not change during a rollout, so values and
old log-probs come from one batched pass after it; GAE in numpy; a same-step vector env without
SyncVectorEnv's per-step overhead; a one-sample path for the normalisation statistics; parameters and
gradients in one flat buffer each, so zeroing, clipping and Adam are a few ops on one tensor.

More envs per run: `--num-envs N` steps N copies of the task in this process (`--env-backend gym`, the
default) or in envpool's C++ threads (`--env-backend envpool`, MuJoCo tasks, `pip install -e ".[envpool]"`).
Either way every env has its own normalisation statistics, as in CleanRL, and resets in the step that
ends its episode.

More seeds per process: `--num-seeds S` trains seeds --seed .. --seed + S - 1 of this configuration at
once, each the run a single run of that seed is, with one run directory each (`--exp-name` then needs
`{seed}`). At PPO's sizes an op costs the same for S networks as for one, so the seeds' actors and
critics are batched matmuls over their stacked parameters (FlatAdam's (S, P) buffer, PackedMLP) and the
head sees (S, B, ...) outputs, and all seeds' envs are one vector env stepped once a step (their
wrappers in numpy over all envs at once); everything per seed (envs and their statistics, streams, Adam
row, target_kl, divergence) stays per seed. S = 1 is the same code.
"""

import contextlib
import copy
import dataclasses
import functools
import os
import random
import signal
import sys
import time
import warnings
from dataclasses import dataclass
from typing import Annotated

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
import tyro
from torch import nn

from array_ops import ops
from policies import HEADS, head_hyperparameters, hyperparameters, make_head
from tgppo.envs import at_bound, find_wrapper, make_env, make_envs
from tgppo.runlog import (
    DIVERGENCE_FIELDS,
    MODEL_FILE,
    OBS_RMS_FILE,
    UPDATE_FIELDS,
    ConfigError,
    RunLog,
    StopSignals,
    import_wandb,
    mean_or_none,
    run_dir_for,
)

# A packed run's stacked parameters are strided views of the flat buffer (FlatAdam), whose gradients
# autograd accumulates in place all the same; torch warns that such a layout "may impair performance".
warnings.filterwarnings("ignore", "grad and param do not obey the gradient layout contract", UserWarning)


def _int(text: str) -> int:
    """An int flag that also takes '1e6'."""
    value = float(text)
    if not value.is_integer():
        raise ValueError(f"expected an integer, got {text}")
    return int(value)


# An int on the command line that also takes 1e6, as a float-typed flag would.
Int = Annotated[int, tyro.constructors.PrimitiveConstructorSpec(
    nargs=1, metavar="INT", instance_from_str=lambda args: _int(args[0]),
    is_instance=lambda value: isinstance(value, int), str_from_instance=lambda value: [str(value)],
)]  # fmt: skip


@dataclass
class Args:
    """The trainer's flags, a field each with its help below it (tyro); the heads' own are added below."""

    exp_name: str = ""
    """the run directory's name under --logdir (default: env__policy__seed__time); sweeps name runs"""
    seed: Int = 1
    """seed of the experiment"""
    num_seeds: Int = 1
    """train seeds --seed .. --seed + S - 1 in this process, batched, one run directory each"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True` (as CleanRL; this trainer runs on CPU)"""
    torch_threads: Int = 1
    """torch intra-op threads; 1 is fastest at these sizes (2 made CleanRL's update 10x slower here)"""
    logdir: str = "runs"
    """directory under which each run gets its own directory"""
    save_model: bool = False
    """whether to save the agent's state_dict (and the observation statistics) in the run directory"""
    eval_episodes: Int = 0
    """number of deterministic evaluation episodes (the head's deterministic action) after training"""
    track: bool = False
    """log the run to Weights & Biases: its flags, name and TensorBoard scalars (also WANDB_MODE=offline)"""
    wandb_project_name: str = "tgppo"
    """the W&B project that --track logs to"""
    wandb_entity: str = ""
    """the W&B entity (user or team) of that project; empty: your default entity"""
    capture_video: bool = False
    """record env 0's episodes 0, 1, 8, 27, ..., 1000, 2000, ... as mp4s in the run directory's videos/"""

    # Algorithm specific arguments
    env: str = "HalfCheetah-v4"
    """the id of the gymnasium environment (bounded Box action space)"""
    policy: Annotated[str, tyro.conf.arg(help=f"the policy head: {', '.join(HEADS)}")] = "gaussian"
    sigma_init: float = 0.5
    """initial scale of the policy distribution (the paper's 0.5; CleanRL's is 1.0)"""
    total_timesteps: Int = 1000000
    """total timesteps of the experiments"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    num_envs: Int = 1
    """the number of parallel game environments"""
    env_backend: str = "gym"
    """how the envs are stepped: gym (in this process, one after another) or envpool (C++ threads)"""
    num_steps: Int = 2048
    """the number of steps to run in each environment per policy rollout"""
    anneal_lr: bool = True
    """Toggle learning rate annealing for policy and value networks"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda for the general advantage estimation"""
    num_minibatches: Int = 32
    """the number of mini-batches"""
    update_epochs: Int = 10
    """the K epochs to update the policy"""
    norm_adv: bool = True
    """Toggles advantages normalization"""
    clip_coef: float = 0.2
    """the surrogate clipping coefficient"""
    clip_vloss: bool = True
    """Toggles whether or not to use a clipped loss for the value function, as per the paper."""
    ent_coef: float = 0.0
    """coefficient of the entropy (0.01 with the gaussian head is the paper's GEntmax)"""
    vf_coef: float = 0.5
    """coefficient of the value function"""
    max_grad_norm: float = 0.5
    """the maximum norm for the gradient clipping"""
    target_kl: float | None = None
    """the target KL divergence threshold"""


def with_head_hyperparameters(base: type) -> type:
    """The Args dataclass `base` with a field for each registered head's own hyperparameters (their
    declarations, policies.Hyperparameter: sa-tgaussian's k and d_min are --k and --d-min), after its own."""
    heads = {key: [n for n, cls in HEADS.items() if key in cls.hyperparameters] for key in hyperparameters()}
    taken = {f.name for f in dataclasses.fields(base)} & set(heads)
    if taken:
        raise ValueError(f"head hyperparameters named as the trainer's own flags: {', '.join(sorted(taken))}")
    fields = [
        (key, Annotated[float, tyro.conf.arg(help=f"{hp.help} ({', '.join(heads[key])})")], hp.default)
        for key, hp in hyperparameters().items()
    ]
    cls = dataclasses.make_dataclass("Args", fields, bases=(base,))
    cls.__module__, cls.__doc__ = base.__module__, base.__doc__
    return cls


# The heads' own hyperparameters are flags too, from their classes (policies.Hyperparameter).
Args = with_head_hyperparameters(Args)


def parse_args(argv=None) -> Args:
    """CLI flags from the dataclass fields and their docstrings (tyro, as CleanRL's), named as CleanRL's:
    --total-timesteps, --no-anneal-lr."""
    return tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])


def check_args(args: Args) -> None:
    """Values that would crash later (a ZeroDivisionError, a torch error after a whole rollout) or
    train on silently (a negative learning rate, k = inf) stop here, each naming its flag."""

    def flag(name):
        return "--" + name.replace("_", "-")

    at_least_1 = ["num_seeds", "num_envs", "num_steps", "num_minibatches", "update_epochs", "total_timesteps"]
    for name in [*at_least_1, "torch_threads"]:
        if getattr(args, name) < 1:
            raise ConfigError(f"{flag(name)} must be at least 1 (got {getattr(args, name)})")
    last_seed = args.seed + max(args.num_seeds, 1) - 1
    if not 0 <= args.seed <= last_seed < 2**32 - 10_000:  # numpy's seeds; evaluation's env: seed + 10000
        packed = f" with --num-seeds {args.num_seeds}" if args.num_seeds > 1 else ""
        top = 2**32 - 10_000 - max(args.num_seeds, 1) + 1
        raise ConfigError(f"--seed must be in [0, {top}){packed} (got {args.seed})")
    if args.eval_episodes < 0:
        raise ConfigError(f"--eval-episodes must be >= 0 (got {args.eval_episodes})")
    for name in ["gamma", "gae_lambda"]:
        if not 0 <= getattr(args, name) <= 1:
            raise ConfigError(f"{flag(name)} must be in [0, 1] (got {getattr(args, name)})")
    heads = [key for key, hp in hyperparameters().items() if hp.positive]
    positive = ["learning_rate", "sigma_init", *heads, "max_grad_norm", "clip_coef"]
    for name in positive + ([] if args.target_kl is None else ["target_kl"]):
        if not 0 < getattr(args, name) < np.inf:
            raise ConfigError(f"{flag(name)} must be a finite number > 0 (got {getattr(args, name)})")
    for name in ["ent_coef", "vf_coef"]:
        if not 0 <= getattr(args, name) < np.inf:
            raise ConfigError(f"{flag(name)} must be a finite number >= 0 (got {getattr(args, name)})")
    need, available = memory_estimate(args), available_memory()
    if available is not None and need > available:
        per_seed = need / args.num_seeds
        raise ConfigError(
            f"--num-seeds {args.num_seeds} needs about {need / 2**30:,.1f} GiB of memory (about "
            f"{per_seed / 2**20:.0f} MiB a seed: {args.num_envs} env(s) and rollout buffers of {args.num_steps} "
            f"steps each), and this machine has {available / 2**30:.1f} GiB available: use --num-seeds "
            f"{max(1, int(available // per_seed))} or fewer"
        )
    if args.num_seeds > 1 and args.exp_name and "{seed}" not in args.exp_name:
        raise ConfigError(
            f"--num-seeds {args.num_seeds} writes one run directory a seed: put {{seed}} in --exp-name "
            f"(e.g. --exp-name '{args.exp_name}__{{seed}}')"
        )
    if args.num_seeds > 1 and args.track:
        raise ConfigError("--track logs one W&B run a process: use --num-seeds 1 with --track")
    name = args.exp_name.replace("{seed}", str(args.seed))
    if name and (os.path.basename(name) != name or name in (".", "..")):
        raise ConfigError(f"--exp-name must be one directory name inside --logdir, no '/' (got {name!r})")


# ----------------------------------------------------------------------------------------------------
# Agent
# ----------------------------------------------------------------------------------------------------
SQRT2 = np.sqrt(2)  # CleanRL's hidden-layer gain


def layer_init(layer, std=SQRT2, bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


def mlp(x, layers, linear):
    """CleanRL's 64-64 tanh network, the one definition of its math: tanh(tanh(x W1' + b1) W2' + b2) W3' + b3.

    For torch tensors or numpy arrays (array_ops), one network or S of them (a leading seed axis), so that
    training, the rollout and evaluation compute one function. `layers` are the three (weight, bias) pairs as
    `linear(x, w, b)` takes them; each path keeps its own product, because the kernel and the layout of the
    weights it reads decide the rounding: F.linear on an Agent's own (out, in) weights (evaluation,
    MLP.forward), batched products on the flat buffer's (S, out, in) views (training, PackedMLP.linear),
    numpy's matmul on transposed views of the live weights (the rollout and stochastic evaluation,
    numpy_forward)."""
    tanh = ops(x).tanh
    (w1, b1), (w2, b2), (w3, b3) = layers
    return linear(tanh(linear(tanh(linear(x, w1, b1)), w2, b2)), w3, b3)


def numpy_linear(x, w, b):
    """x w + b in numpy, w the transposed view (in, out), or (S, in, out), of a layer's weight."""
    return x @ w + b


def numpy_forward(layers):
    """mlp in numpy on views of the live weights (they move with every optimizer step, and the rollout reads
    them as they are for it): at the rollout's batch of one torch's per-op overhead (~1.5 us an op on this
    CPU, array_ops) is most of the cost, ~35 us against ~8 us."""
    views = [(w.detach().numpy().swapaxes(-1, -2), b.detach().numpy()) for w, b in layers]
    return lambda x: mlp(x, views, numpy_linear)


class MLP(nn.Module):
    """CleanRL's 64-64 tanh network with orthogonal init (its math: mlp). The forward calls the layers'
    functions, not the three Linear modules as nn.Sequential would, which costs ~15 us more per call here."""

    def __init__(self, in_dim: int, out_dim: int, out_std: float):
        super().__init__()
        self.l1 = layer_init(nn.Linear(in_dim, 64))
        self.l2 = layer_init(nn.Linear(64, 64))
        self.l3 = layer_init(nn.Linear(64, out_dim), std=out_std)

    def layers(self):
        return [(layer.weight, layer.bias) for layer in (self.l1, self.l2, self.l3)]

    def numpy_forward(self):
        """forward in numpy (numpy_forward), for a batch of one."""
        return numpy_forward(self.layers())

    def forward(self, x):
        return mlp(x, self.layers(), F.linear)


class Agent(nn.Module):
    """Separate actor and critic as CleanRL's; the head (with its learnable state-independent log-scale,
    where it has one) is a submodule, so the optimizer sees its parameters."""

    def __init__(self, obs_dim: int, head: nn.Module):
        super().__init__()
        self.critic = MLP(obs_dim, 1, 1.0)
        self.actor = MLP(obs_dim, head.n_outputs, 0.01)
        self.head = head


class FlatAdam:
    """torch.optim.Adam and nn.utils.clip_grad_norm_ over modules' parameters kept in one flat buffer.

    Every parameter and its gradient become views into one flat tensor each, of shape (S, P): row s holds
    module s's parameters (S modules of one layout: a packed run's seeds; S = 1 for one module). Autograd
    accumulates into an existing .grad in place, so backward fills the flat gradient; zeroing, clipping and
    the Adam step are then a few ops on one tensor, instead of torch.optim's bookkeeping and loops over 13
    tensors. The arithmetic is that of torch's single-tensor Adam and of clip_grad_norm_, op for op, row by
    row (tests/test_train.py checks it bit for bit against them); on this CPU it saves ~0.4 ms of a ~1.5 ms
    minibatch step. `stacked` holds the same memory as one (S, ...) leaf per parameter, for batched ops.
    """

    def __init__(self, modules, lr: float, eps: float = 1e-5, betas=(0.9, 0.999)):
        modules = [modules] if isinstance(modules, nn.Module) else list(modules)
        flat = [torch.cat([p.detach().reshape(-1) for p in m.parameters()]) for m in modules]
        self.param = torch.stack(flat)
        self.grad = torch.zeros_like(self.param)
        rows, self.stacked, offset = len(modules), {}, 0
        for name, p in modules[0].named_parameters():
            n = p.numel()
            for row, m in enumerate(modules):
                q = m.get_parameter(name)
                q.data = self.param[row, offset : offset + n].view_as(q)
                q.grad = self.grad[row, offset : offset + n].view_as(q)
            # (S, out, in) weights; vectors as (S, 1, n), which broadcast against a batch (S, B, n)
            shape = (rows, *p.shape) if p.ndim > 1 else (rows, 1, *p.shape)
            q = self.stacked[name] = nn.Parameter(torch.empty(0))
            q.data = self.param[:, offset : offset + n].view(shape)
            q.grad = self.grad[:, offset : offset + n].view(shape)
            offset += n
        self.exp_avg = torch.zeros_like(self.param)
        self.exp_avg_sq = torch.zeros_like(self.param)
        self.lr, self.eps, (self.beta1, self.beta2) = lr, eps, betas
        self.steps = np.zeros(rows, np.int64)  # per row: a row that sits out a step keeps its count

    def zero_grad(self):
        self.grad.zero_()

    def clip_grad_norm_(self, max_norm: float):
        """grad *= min(max_norm / (||grad|| + 1e-6), 1), the norm taken over each row's parameters."""
        total_norm = torch.linalg.vector_norm(self.grad, dim=1, keepdim=True)
        self.grad.mul_(torch.clamp(max_norm / (total_norm + 1e-6), max=1.0))

    @torch.no_grad()
    def step(self, rows=None):
        """Adam on every row, or only on `rows` (indices): the others' parameters and state stay as they
        are (a seed stopped by target_kl or ended by divergence). Rows at the same step count go in one
        op per quantity, the others one row at a time; either way with Python-float bias corrections."""
        if rows is None:
            rows = np.arange(len(self.steps))
        self.steps[rows] += 1
        if len(rows) == len(self.steps) and (self.steps == self.steps[0]).all():
            self._step(slice(None), int(self.steps[0]))
        else:
            for row in rows:
                self._step(int(row), int(self.steps[row]))

    def _step(self, rows, steps: int):
        param, grad = self.param[rows], self.grad[rows]
        exp_avg, exp_avg_sq = self.exp_avg[rows], self.exp_avg_sq[rows]
        exp_avg.lerp_(grad, 1 - self.beta1)
        exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
        bias_correction1 = 1 - self.beta1 ** float(steps)
        bias_correction2 = 1 - self.beta2 ** float(steps)
        denom = (exp_avg_sq.sqrt() / bias_correction2**0.5).add_(self.eps)
        param.addcdiv_(exp_avg, denom, value=-self.lr / bias_correction1)


@functools.cache
def batch_one_rounds_otherwise(n_in: int, n_out: int, rows: int, grads: tuple[bool, bool]) -> bool:
    """Whether torch's batched product (S, rows, n_in) x (S, n_in, n_out) (and, where grads says so, its
    backward products for the input and for the weight and bias) gives the first of two batch entries
    other numbers at S = 1 than at S = 2, on this machine. At S = 1 torch takes addmm's path, where MKL
    computes some shapes (a one-column product: the critic's output layer) with other kernels than the
    batched product of two or more seeds, and rounds otherwise. Which shapes is the BLAS's choice, per CPU,
    so it is probed: once per shape, on random numbers."""
    gen = torch.Generator().manual_seed(0)
    x, w, b, g = (torch.randn((2, *shape), generator=gen)
                  for shape in [(rows, n_in), (n_out, n_in), (1, n_out), (rows, n_out)])  # fmt: skip
    outputs = []
    for S in (1, 2):
        with torch.inference_mode(False), torch.enable_grad():  # whatever mode the caller is in
            x_, w_, b_ = (
                t[:S].clone().requires_grad_(need) for t, need in zip((x, w, b), (*grads, grads[1]))
            )
            y = torch.baddbmm(b_, x_, w_.transpose(1, 2))
            if any(grads):
                # y's gradient is exactly g (sum's is 1, times g), as y.backward(g) would give it, but a
                # scalar's backward: a tensor's imports torch.fx's symbolic shapes, and so sympy, ~1 s.
                (y * g[:S]).sum().backward()
        outputs.append([t[0] for t in (y, x_.grad, w_.grad, b_.grad) if t is not None])
    return not all(torch.equal(one, two) for one, two in zip(*outputs))


class PackedMLP:
    """S MLPs of one layout as one: the weights are FlatAdam.stacked's (S, out, in) views of the S modules'
    parameters, the forward mlp with batched products over x of shape (S, N, in) (torch.baddbmm, linear;
    numpy's matmul, numpy_forward).

    A lone seed (S = 1) gets the numbers it would get in a pack: a layer whose batch-one product rounds
    otherwise (batch_one_rounds_otherwise) goes through the batched kernel as the first of two, beside
    zeros, so a seed's figures do not depend on how it was packed (tests/test_pack.py)."""

    def __init__(self, stacked: dict, prefix: str):
        self.layers = [(stacked[f"{prefix}.{name}.weight"], stacked[f"{prefix}.{name}.bias"])
                       for name in ("l1", "l2", "l3")]  # fmt: skip

    @staticmethod
    def linear(x, w, b):
        if x.shape[0] == 1:  # a lone seed: the probe decides, on this call's shapes and gradients
            grads = (torch.is_grad_enabled() and x.requires_grad, torch.is_grad_enabled() and w.requires_grad)
            if batch_one_rounds_otherwise(w.shape[2], w.shape[1], x.shape[1], grads):
                x, w, b = (torch.cat([t, t.new_zeros(t.shape)]) for t in (x, w, b))
                return torch.baddbmm(b, x, w.transpose(1, 2))[:1]
        return torch.baddbmm(b, x, w.transpose(1, 2))

    def __call__(self, x):
        return mlp(x, self.layers, self.linear)

    def numpy_forward(self):
        """MLP.numpy_forward for the S networks at once, on x of shape (S, N, in)."""
        return numpy_forward(self.layers)


def packed_head(heads: list, stacked: dict):
    """One head for S seeds: a copy of seed 0's whose parameters are FlatAdam.stacked's (S, 1, n) views,
    so that on actor outputs (S, B, n_outputs) every method broadcasts each seed's log_std over its own
    batch (the truncated heads' node reduces log_std's gradient to that shape: policies._sum_to)."""
    head = copy.deepcopy(heads[0])
    for name, p in head.named_parameters():
        p.data, p.grad = stacked[f"head.{name}"].data, stacked[f"head.{name}"].grad
    return head


# ----------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------
def batch_sizes(args: Args) -> tuple[int, int, int]:
    """(batch_size, minibatch_size, num_iterations), or a ConfigError naming the flag to change."""
    batch_size = args.num_envs * args.num_steps
    if batch_size % args.num_minibatches:
        raise ConfigError(
            f"the batch (num_envs * num_steps = {args.num_envs} * {args.num_steps} = {batch_size}) is not "
            f"divisible by --num-minibatches {args.num_minibatches}: choose a divisor of {batch_size}"
        )
    num_iterations = args.total_timesteps // batch_size
    if num_iterations < 1:
        raise ConfigError(
            f"--total-timesteps {args.total_timesteps} is less than one batch ({batch_size} steps)"
        )
    return batch_size, batch_size // args.num_minibatches, num_iterations


def seed_args(args: Args) -> list[Args]:
    """Each packed seed's Args: its seed, and --exp-name's {seed} filled in (check_args requires it)."""
    return [
        dataclasses.replace(args, seed=seed, exp_name=args.exp_name.replace("{seed}", str(seed)))
        for seed in range(args.seed, args.seed + args.num_seeds)
    ]


def make_seeds(runs: list[Args], run_dirs: list[str], wandb):
    """One vector env of every seed's envs (--num-envs each, seeded as its single run seeds them) and each
    seed's Agent, made as a single run of it makes it (torch's generator seeded, then used by the head and
    the networks in that order), one FlatAdam over all of them, and each seed's RunLog (its directory made
    and locked); on failure what was made is closed again."""
    torch.backends.cudnn.deterministic = runs[0].torch_deterministic
    torch.set_num_threads(runs[0].torch_threads)
    hparams = dict(zip(["batch_size", "minibatch_size", "num_iterations"], batch_sizes(runs[0])))
    E = runs[0].num_envs
    video_dirs = [os.path.join(d, "videos") if a.capture_video and i == 0 else None
                  for a, d in zip(runs, run_dirs) for i in range(E)]  # fmt: skip
    a = runs[0]
    envs, agents, logs = make_envs(a.env, len(runs) * E, a.gamma, a.env_backend, video_dirs), [], []
    try:
        obs_dim = int(np.prod(envs.single_observation_space.shape))
        act_dim = int(np.prod(envs.single_action_space.shape))
        for a in runs:
            torch.manual_seed(a.seed)
            try:
                head = make_head(a.policy, act_dim, sigma_init=a.sigma_init, **head_hyperparameters(a))
            except ValueError as e:  # unknown name (the message lists them), a bad sigma_init, k, ...
                raise ConfigError(str(e)) from e
            agents.append(Agent(obs_dim, head))
        optimizer = FlatAdam(agents, lr=runs[0].learning_rate, eps=1e-5)
        for a, run_dir in zip(runs, run_dirs):
            logs.append(RunLog(a, run_dir, wandb, {**vars(a), **hparams}, first_seed=runs[0].seed))
    except BaseException:
        for closable in [envs, *logs]:
            closable.close()
        raise
    return envs, agents, optimizer, logs


def train(args: Args) -> dict | list[dict]:
    """Run PPO as CleanRL's script does for --num-seeds S seeds, each the run a single run of it is, batched
    (arrays are (S, ...)); return the summary written to summary.json (a list, one a seed, for S > 1). A run
    that does not complete raises (Diverged, Interrupted, the error) after writing its summaries."""
    check_args(args)
    batch_size, minibatch_size, num_iterations = batch_sizes(args)
    runs = seed_args(args)
    run_dirs = [run_dir_for(a) for a in runs]  # checked now, made once the envs and heads are known good
    wandb = import_wandb() if args.track else None  # before any env is made
    S, T, E = args.num_seeds, args.num_steps, args.num_envs

    # TRY NOT TO MODIFY: seeding. Per seed as a single run seeds, in the same order of use of torch's
    # generator (head, agent); the global numpy stream of CleanRL's shuffle is a RandomState per seed.
    random.seed(args.seed)
    np.random.seed(args.seed)  # no longer the shuffle's stream, but library code may draw from it
    rngs = [np.random.default_rng(a.seed) for a in runs]  # the rollout's action noise (numpy, see below)
    shufflers = [np.random.RandomState(a.seed) for a in runs]  # np.random.seed(seed); np.random.shuffle
    envs, agents, optimizer, logs = make_seeds(runs, run_dirs, wandb)
    # The S seeds' networks and head as one, on the optimizer's (S, ...) views of their parameters
    actor, critic = PackedMLP(optimizer.stacked, "actor"), PackedMLP(optimizer.stacked, "critic")
    head = packed_head([agent.head for agent in agents], optimizer.stacked)
    obs_shape, act_dim = envs.single_observation_space.shape, head.act_dim

    # ALGO Logic: Storage setup, (seeds, steps, envs) as CleanRL's (steps, envs), in numpy with torch views.
    obs, samples = np.zeros((S, T, E) + obs_shape, np.float32), np.zeros((S, T, E, act_dim), np.float32)
    rewards, dones = np.zeros((2, S, T, E), np.float32)
    b_obs = torch.from_numpy(obs).reshape((S, -1) + obs_shape)  # flatten each seed's batch: views
    b_samples = torch.from_numpy(samples).reshape(S, -1, act_dim)
    seed_rows = torch.arange(S)[:, None]
    live = list(range(S))  # the seeds still training (a diverged one is not)
    errors = []  # the Diverged of the seeds that diverged, raised at the end

    with ending(logs, envs, live):
        # TRY NOT TO MODIFY: start the game
        next_obs = envs.reset([a.seed + i for a in runs for i in range(E)]).reshape((S, E) + obs_shape)
        next_done = np.zeros((S, E), np.float32)
        for iteration in range(1, num_iterations + 1):
            # Annealing the rate if instructed to do so.
            if args.anneal_lr:
                frac = 1.0 - (iteration - 1.0) / num_iterations
                optimizer.lr = frac * args.learning_rate
            rollout_start = time.perf_counter()

            # ------------------------------------------------------------------ rollout
            # Only the actor's forward and the head's sample per step, both in numpy on the parameters
            # as they are for this rollout (numpy_forward, Head.numpy_sampler), each seed's noise from its
            # own generator; values and log-probs come batched below. One env step for all seeds' envs.
            forward, draw = actor.numpy_forward(), head.numpy_sampler()
            # the rollout's noise at once: a Generator's draws are a sequence, so the same as step by step
            noise = np.stack([head.numpy_noise(rngs[i], (T, E), np.float32) for i in range(S)])
            with torch.inference_mode():
                for step in range(T):
                    for i in live:
                        logs[i].global_step += E
                    obs[:, step] = next_obs
                    dones[:, step] = next_done
                    samples[:, step] = draw(forward(obs[:, step]), noise=noise[:, step])
                    actions = head.env_action(torch.from_numpy(samples[:, step])).numpy()
                    next_obs, reward, terminations, truncations, finished = envs.step(
                        actions.reshape(S * E, -1)
                    )
                    next_obs, rewards[:, step] = next_obs.reshape((S, E) + obs_shape), reward.reshape(S, E)
                    # Truncation as CleanRL treats it, kept on purpose (the paper's PPO): done =
                    # terminated or truncated, so a time-limit end is not bootstrapped either (V = 0).
                    next_done = np.logical_or(terminations, truncations).reshape(S, E)
                    for j, episode in finished:
                        logs[j // E].episode(episode)
            update_start = time.perf_counter()

            # ------------------------------------------------------------------ batched pass
            # The parameters did not change during the rollout: one pass gives the values and old
            # log-probs a per-step computation would give, plus the rollout's diagnostics.
            with torch.no_grad():
                out = actor(b_obs)
                b_logprobs = head.log_prob(out, b_samples)
                all_values = critic(torch.cat([b_obs, torch.as_tensor(next_obs, dtype=torch.float32)], 1))
                abar_rollout = at_bound(head.env_action(b_samples)).float().mean((1, 2))
                scale, action_std = head.scale(out).mean((1, 2)), head.action_std(out).mean((1, 2))
            values = all_values[:, :batch_size].numpy().reshape(S, T, E)
            next_value = all_values[:, batch_size:].numpy().reshape(S, E)

            # ------------------------------------------------------------------ advantages (GAE)
            # delta_t = r_t + gamma * V(s_{t+1}) * (1 - d_{t+1}) - V(s_t)
            # A_t     = delta_t + gamma * lambda * (1 - d_{t+1}) * A_{t+1}
            # d_{t+1} is the done flag of the step after t (next_done after the last step).
            nextnonterminal = 1.0 - np.concatenate([dones[:, 1:], next_done[:, None]], 1)
            nextvalues = np.concatenate([values[:, 1:], next_value[:, None]], 1)
            deltas = rewards + args.gamma * nextvalues * nextnonterminal - values
            advantages = np.zeros_like(rewards)
            lastgaelam = np.zeros((S, E), np.float32)
            for t in reversed(range(T)):
                advantages[:, t] = lastgaelam = (
                    deltas[:, t] + args.gamma * args.gae_lambda * nextnonterminal[:, t] * lastgaelam
                )
            returns = advantages + values

            b_advantages, b_returns, b_values = (
                torch.from_numpy(x.reshape(S, -1)) for x in (advantages, returns, values)
            )

            # ------------------------------------------------------------------ update
            b_inds = np.tile(np.arange(batch_size), (S, 1))
            active = np.isin(np.arange(S), live)  # the seeds still updating: target_kl stops a seed's epochs
            ratios, ratio_active = [], []  # every minibatch's ratio and who it counts for, for clipfrac
            stats = {}  # (S,) each: every seed's losses of its last epoch, as CleanRL logs them
            for epoch in range(args.update_epochs):
                for i in np.flatnonzero(active):
                    shufflers[i].shuffle(b_inds[i])
                # One gather per epoch, then each minibatch is a slice: the same rows as CleanRL's
                # b_x[mb_inds], at one index op per tensor and epoch instead of per minibatch.
                perm = torch.from_numpy(b_inds)
                e_obs, e_samples, e_logprobs, e_advantages, e_returns, e_values = (
                    x[seed_rows, perm]
                    for x in (b_obs, b_samples, b_logprobs, b_advantages, b_returns, b_values)
                )
                stepping = None if active.all() else np.flatnonzero(active)  # None: every seed
                for start in range(0, batch_size, minibatch_size):
                    mb = slice(start, start + minibatch_size)
                    out = actor(e_obs[:, mb])
                    newlogprob = head.log_prob(out, e_samples[:, mb])
                    # With ent_coef 0 (the default) the entropy term of the loss is exactly 0 and only the
                    # last minibatch's value is logged (as CleanRL logs it): compute it there alone.
                    with torch.set_grad_enabled(args.ent_coef != 0):
                        last = start + minibatch_size == batch_size
                        entropy = head.entropy(out) if args.ent_coef != 0 or last else torch.zeros((S, 1))
                    newvalue = critic(e_obs[:, mb])
                    logratio = newlogprob - e_logprobs[:, mb]
                    ratio = logratio.exp()
                    ratios.append(ratio.detach())
                    ratio_active.append(active.copy())

                    mb_advantages = e_advantages[:, mb]
                    if args.norm_adv:  # per seed
                        mb_advantages = (mb_advantages - mb_advantages.mean(1, keepdim=True)) / (
                            mb_advantages.std(1, keepdim=True) + 1e-8
                        )

                    # Policy loss (per seed: means over each seed's minibatch)
                    pg_loss1 = -mb_advantages * ratio
                    pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
                    pg_loss = torch.max(pg_loss1, pg_loss2).mean(1)

                    # Value loss
                    newvalue = newvalue.view(S, -1)
                    mb_returns = e_returns[:, mb]
                    if args.clip_vloss:
                        mb_values = e_values[:, mb]
                        v_loss_unclipped = (newvalue - mb_returns) ** 2
                        v_clipped = mb_values + torch.clamp(
                            newvalue - mb_values, -args.clip_coef, args.clip_coef
                        )
                        v_loss_clipped = (v_clipped - mb_returns) ** 2
                        v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean(1)
                    else:
                        v_loss = 0.5 * ((newvalue - mb_returns) ** 2).mean(1)

                    entropy_loss = entropy.mean(1)
                    # The seeds' parameters are disjoint: the sum's gradient is each seed's own loss's.
                    loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

                    optimizer.zero_grad()
                    loss.sum().backward()
                    optimizer.clip_grad_norm_(args.max_grad_norm)
                    optimizer.step(stepping)

                # calculate approx_kl http://joschu.net/blog/kl-approx.html
                # CleanRL computes it in every minibatch but only uses the epoch's last one (target_kl, logs).
                with torch.no_grad():
                    old_approx_kl = (-logratio).mean(1)
                    approx_kl = ((ratio - 1) - logratio).mean(1)
                    epoch_stats = (v_loss, pg_loss, entropy_loss, old_approx_kl, approx_kl)
                    took = torch.from_numpy(active)  # a seed that stopped keeps its last epoch's
                    stats = {key: value.detach() if epoch == 0 else torch.where(took, value, stats[key])
                             for key, value in zip(UPDATE_FIELDS[6:11], epoch_stats)}  # fmt: skip
                if args.target_kl is not None:
                    active &= (approx_kl <= args.target_kl).numpy()
                if not active.any():
                    break
            seconds = {"rollout": update_start - rollout_start, "env": envs.take_step_seconds(),
                       "update": time.perf_counter() - update_start}  # fmt: skip
            diagnostics = {"aBAR_rollout": abar_rollout, "scale": scale, "action_std": action_std, **stats}
            rows = update_rows(diagnostics, ratios, ratio_active, args.clip_coef, returns, values)
            for i in list(live):
                diverged = record_update(logs[i], rows[i], optimizer.lr, seconds, iteration,
                                         samples[i], obs[i], rewards[i], optimizer.param[i])  # fmt: skip
                if diverged:  # ends this seed only
                    errors.append(diverged)
                    live.remove(i)
                    envs.stop(slice(i * E, (i + 1) * E))
            if not live:
                break
            print_progress(args, [logs[i] for i in live], num_iterations * batch_size)

        # Each seed's end on its own: one that finished is complete whatever a later one's end does.
        for i in list(live):
            try:
                finish_seed(runs[i], logs[i], agents[i], envs.obs_rms(i * E))
            except Exception as e:  # noqa: BLE001 (raised below, once every seed has ended)
                logs[i].status, logs[i].extra["error"] = "failed", f"{type(e).__name__}: {e}"
                errors.append(e)
            live.remove(i)
    if errors:
        raise errors[0]
    results = [log.result for log in logs]
    return results[0] if S == 1 else results


@contextlib.contextmanager
def ending(logs: list, envs, live: list):
    """The training block: SIGINT and SIGTERM interrupt it (StopSignals), torch.distributions' argument
    validation is off inside it, and every seed's summary is written when it ends, on success, signals
    and errors alike (an exception then propagates unchanged); the seeds still running are the ones an
    error fails."""
    # Argument validation of torch.distributions costs several ops per call; the heads are tested with it
    # on. The default is global: the finally puts back the caller's.
    validate_args = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    signals = StopSignals().__enter__()
    try:
        yield
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM (Interrupted), or a KeyboardInterrupt from the env
        for log in logs:
            log.extra["signal"] = signal.Signals(getattr(e, "signum", signal.SIGINT)).name
        raise
    except Exception as e:
        for i in live:
            logs[i].status, logs[i].extra["error"] = "failed", f"{type(e).__name__}: {e}"
        raise
    finally:
        signals.hold()
        for log in logs:
            log.close()
        envs.close()
        torch.distributions.Distribution.set_default_validate_args(validate_args)
        signals.__exit__(*sys.exc_info())


def update_rows(diagnostics: dict, ratios: list, ratio_active: list, clip_coef: float, returns, values):
    """The S seeds' update rows {name: float} (but step, learning rate and SPS): `diagnostics` ({name:
    (S,)}), clipfrac from every minibatch's ratio (S, B) and the seeds it counted for, explained variance."""
    # CleanRL's mean of the per-minibatch clip fractions (the minibatches have equal sizes), over the
    # minibatches each seed took part in.
    clipped = ((torch.stack(ratios, 1) - 1.0).abs() > clip_coef).float().mean(2)
    took_part = torch.from_numpy(np.stack(ratio_active, 1)).float()
    clipfrac = (clipped * took_part).sum(1) / took_part.sum(1).clamp(min=1)
    S = len(returns)
    var_y, var_res = np.var(returns.reshape(S, -1), 1), np.var((returns - values).reshape(S, -1), 1)
    explained_var = 1 - var_res / np.where(var_y == 0, np.nan, var_y)  # NaN for constant returns
    columns = {**diagnostics, "losses/clipfrac": clipfrac, "losses/explained_variance": explained_var}
    columns = {key: np.asarray(value, np.float64).tolist() for key, value in columns.items()}
    return [dict(zip(columns, row)) for row in zip(*columns.values())]


def record_update(log: RunLog, row: dict, lr, seconds, iteration, samples, obs, rewards, param):
    """A seed's update row (its per-seed values in `row`) logged, then the divergence check of its
    quantities (samples, obs, rewards, parameters): a diverged seed's log is closed, its Diverged returned
    (None if it did not diverge)."""
    for phase, value in seconds.items():
        log.seconds[phase] += value
    # The update's row: the losses and diagnostics of updates.csv, TensorBoard and the progress line.
    sps = int(log.global_step / (time.time() - log.start_time))
    row = {"global_step": log.global_step, **row, "learning_rate": lr, "SPS": sps}
    log.update(row)
    try:
        check_finite(iteration, log.global_step, log.args, samples, obs, rewards, row, param)
    except Diverged as e:
        log.status, log.extra["diverged"] = "diverged", e.where
        log.close()
        return e
    return None


def print_progress(args: Args, logs: list, total_steps: int) -> None:
    """One line for all running seeds: steps per seed, aggregate SPS, means over the seeds."""
    recent = [mean_or_none([e["return"] for e in log.episodes[-10:]]) for log in logs]
    recent = [r for r in recent if r is not None]
    rows = [log.updates[-1] for log in logs]
    seeds = f"seed {logs[0].args.seed}" if len(logs) == 1 else f"{len(logs)} seeds from {logs[0].args.seed}"
    print(
        f"[{args.policy} {args.env} {seeds}] step {logs[0].global_step:>8}/{total_steps} "
        f"| {sum(r['SPS'] for r in rows):>5} SPS | return(last 10) "
        f"{'   n/a' if not recent else f'{np.mean(recent):8.1f}'} "
        + " | ".join(
            f"{name} {np.mean([r[key] for r in rows]):.3f}"
            for name, key in [("aBAR", "aBAR_rollout"), ("scale", "scale"), ("action std", "action_std")]
        ),
        flush=True,
    )


def finish_seed(args: Args, log: RunLog, agent: Agent, obs_rms) -> None:
    """A seed's end of training: its model (--save-model), its evaluation (--eval-episodes), status;
    obs_rms: its env 0's observation statistics (per env, as CleanRL's), which --eval-episodes uses."""
    log.train_seconds = time.time() - log.start_time
    # clones: the parameters are views of the packed buffer, which torch.save would write whole
    state = {k: v.clone() for k, v in agent.state_dict().items()}
    if args.save_model:
        model_path = os.path.join(log.run_dir, MODEL_FILE)
        torch.save(state, model_path)
        np.savez(
            os.path.join(log.run_dir, OBS_RMS_FILE), mean=obs_rms.mean, var=obs_rms.var, count=obs_rms.count
        )
        print(f"model saved to {model_path}")
    if args.eval_episodes > 0:
        # What `evaluate.py RUN_DIR` runs too, with the same seeds on the same layout of the weights.
        env = make_env(args.env, args.gamma)()
        obs_dim, act_dim = agent.actor.l1.in_features, agent.head.act_dim
        eval_returns, eval_abars = run_episodes(
            env,
            make_agent(args, obs_dim, act_dim, state),
            obs_rms,
            args.eval_episodes,
            args.seed + EVAL_SEED_OFFSET,
        )
        for idx, episodic_return in enumerate(eval_returns):
            log.writer.add_scalar("eval/episodic_return", episodic_return, idx)
        log.extra.update(eval_return=float(np.mean(eval_returns)), eval_abar=float(np.mean(eval_abars)))
        print(f"eval: mean return {log.extra['eval_return']:.1f} "
              f"over {args.eval_episodes} deterministic episodes")  # fmt: skip
    log.status = "complete"


def check_finite(update, global_step, args, samples, obs, rewards, row, param) -> None:
    """Raise Diverged at the first non-finite quantity of this update, in the order they are computed;
    once per update, so that the rollout pays nothing per step. NaN actions reach the env for at most
    the rollout that produced them: NaN parameters stop the run before the next one."""
    quantity = first_non_finite({
        "actions": samples, "observations": obs, "rewards": rewards,
        **{key: row[key] for key in DIVERGENCE_FIELDS}, "parameters": param,
    })  # fmt: skip
    if quantity:
        raise Diverged(quantity, update, global_step, args)


class Diverged(Exception):
    """A non-finite value in the update's quantities; `where` goes to summary.json."""

    def __init__(self, quantity: str, update: int, global_step: int, args: Args):
        self.where = {"quantity": quantity, "update": update, "global_step": global_step}
        super().__init__(
            f"training diverged at update {update} (step {global_step}): non-finite {quantity}. The usual "
            f"cause is a step too large for the task: lower --learning-rate (here {args.learning_rate:g}, "
            f"default {Args.learning_rate:g}) or --max-grad-norm (here {args.max_grad_norm:g})"
        )


def first_non_finite(quantities: dict) -> str | None:
    """The name of the first quantity holding a NaN or an infinity, if any (one check per array)."""
    for name, value in quantities.items():
        if not (torch.isfinite(value).all() if isinstance(value, torch.Tensor) else np.isfinite(value).all()):
            return name
    return None


# A seed's memory, as measured here (max RSS, HalfCheetah-v4: ~11 MiB a seed more per seed packed): a MuJoCo
# env with its wrappers, and per rollout step the buffers, the batched pass's activations and the epoch's
# gathered copies (a few KiB for observations of up to a few hundred numbers).
ENV_BYTES, STEP_BYTES = 8 * 2**20, 2 * 2**10


def memory_estimate(args: Args) -> int:
    """Bytes that --num-seeds S allocates, about: what --num-seeds checks before making anything."""
    return args.num_seeds * args.num_envs * (ENV_BYTES + args.num_steps * STEP_BYTES)


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo (Linux), else the physical memory, else None (not checked)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


# ----------------------------------------------------------------------------------------------------
# Evaluation: the trainer's --eval-episodes, and `evaluate.py RUN_DIR` (tgppo/evaluate.py)
# ----------------------------------------------------------------------------------------------------
EVAL_SEED_OFFSET = 10_000
"""Evaluation episodes start from the run's seed + 10,000, apart from the training envs' seeds."""


def run_episodes(env: gym.Env, agent, obs_rms, episodes: int, seed: int, stochastic: bool = False) -> tuple:
    """`episodes` episodes of the agent in env (make_env's stack), normalised with obs_rms, frozen; env is
    closed at the end, which writes a video still being recorded. Deterministic: the head's deterministic
    action; stochastic: the trainer's rollout sampler, on a numpy Generator seeded with seed. The first
    reset is seeded with seed. Returns (returns, aBARs) of the episodes."""
    norm = find_wrapper(env, gym.wrappers.NormalizeObservation)
    norm.obs_rms = obs_rms
    norm.update_running_mean = False
    find_wrapper(env, gym.wrappers.NormalizeReward).update_running_mean = False
    head = agent.head
    actor, draw, rng = agent.actor.numpy_forward(), head.numpy_sampler(), np.random.default_rng(seed)
    returns, abars = [], []
    try:
        obs, _ = env.reset(seed=seed)
        with torch.inference_mode():
            while len(returns) < episodes:
                x = np.asarray(obs, np.float32)[None]
                if stochastic:
                    action = head.env_action(torch.from_numpy(draw(actor(x), rng)))[0].numpy()
                else:
                    action = head.deterministic(agent.actor(torch.from_numpy(x)))[0].numpy()
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    returns.append(float(info["episode"]["r"]))
                    abars.append(float(info["episode"]["abar"]))
                    if len(returns) < episodes:  # no reset after the last: it would start a video
                        obs, _ = env.reset()
    finally:
        env.close()
    return returns, abars


def make_agent(args: Args, obs_dim: int, act_dim: int, state: dict) -> Agent:
    """An Agent of the run's settings holding `state` (a state_dict) in parameters of its own: the layout
    of the weights both evaluations use, so that the trainer's --eval-episodes and evaluate.py give the
    same figures to the bit (the trainer's live parameters are views into its optimizer's flat buffer,
    where the BLAS may round otherwise)."""
    head = make_head(args.policy, act_dim, sigma_init=args.sigma_init, **head_hyperparameters(args))
    agent = Agent(obs_dim, head)
    agent.load_state_dict(state)
    return agent


if __name__ == "__main__":
    cli_args = parse_args()
    try:
        train(cli_args)
    except (ConfigError, Diverged) as e:  # bad input, or a diverged run: say what to fix, without a traceback
        sys.exit(f"error: {e}")
    except KeyboardInterrupt as e:  # summary.json already says "interrupted"; the shell's code for the signal
        sys.exit(128 + getattr(e, "signum", signal.SIGINT))
