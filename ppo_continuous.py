"""PPO for bounded continuous control with a choice of policy head (the paper's Experimental Setup).

A faithful port of CleanRL's `ppo_continuous_action.py` (the paper's PPO), with two differences, both
the paper's: the initial scale is `--sigma-init` 0.5 (CleanRL: 1.0), and every task's actions are
rescaled to [-1, 1]. The policy head (policies.py) turns the actor's output into a distribution; the
loop never asks which head it holds; the environments (wrappers, vector envs) are in envs.py. Per run it logs to TensorBoard, episodes.csv, updates.csv and an
atomically written summary.json, all in one directory under `--logdir`.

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
"""

import csv
import json
import os
import random
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Annotated

import numpy as np
import torch
import torch.nn.functional as F
import tyro
from torch import nn
from torch.utils.tensorboard import SummaryWriter

from envs import ConfigError, at_bound, make_env, make_envs
from policies import HEADS, make_head
from variants import lock_run_dir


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
    exp_name: str = ""
    """the run directory's name under --logdir (default: env__policy__seed__time); sweeps name runs"""
    seed: Int = 1
    """seed of the experiment"""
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
    k: float = 2.0
    """exponent k of the scale discount of sa-tgaussian (eq. 8)"""
    d_min: float = 0.01
    """discount at the bounds d_min of sa-tgaussian (eq. 8)"""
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


def parse_args(argv=None) -> Args:
    """CLI flags from the dataclass fields and their docstrings (tyro, as CleanRL's), named as CleanRL's:
    --total-timesteps, --no-anneal-lr."""
    return tyro.cli(Args, args=argv, description=__doc__.split("\n\n")[0])


def check_args(args: Args) -> None:
    """Values that would crash later (a ZeroDivisionError, a torch error after a whole rollout) or
    train on silently (a negative learning rate, k = inf) stop here, each naming its flag."""

    def flag(name):
        return "--" + name.replace("_", "-")

    at_least_1 = ["num_envs", "num_steps", "num_minibatches", "update_epochs", "total_timesteps"]
    for name in [*at_least_1, "torch_threads"]:
        if getattr(args, name) < 1:
            raise ConfigError(f"{flag(name)} must be at least 1 (got {getattr(args, name)})")
    if not 0 <= args.seed < 2**32 - 10_000:  # numpy's seeds; evaluation seeds its env at seed + 10000
        raise ConfigError(f"--seed must be in [0, 2**32 - 10000) (got {args.seed})")
    if args.eval_episodes < 0:
        raise ConfigError(f"--eval-episodes must be >= 0 (got {args.eval_episodes})")
    for name in ["gamma", "gae_lambda"]:
        if not 0 <= getattr(args, name) <= 1:
            raise ConfigError(f"{flag(name)} must be in [0, 1] (got {getattr(args, name)})")
    positive = ["learning_rate", "sigma_init", "k", "d_min", "max_grad_norm", "clip_coef"]
    for name in positive + ([] if args.target_kl is None else ["target_kl"]):
        if not 0 < getattr(args, name) < np.inf:
            raise ConfigError(f"{flag(name)} must be a finite number > 0 (got {getattr(args, name)})")
    for name in ["ent_coef", "vf_coef"]:
        if not 0 <= getattr(args, name) < np.inf:
            raise ConfigError(f"{flag(name)} must be a finite number >= 0 (got {getattr(args, name)})")
    name = args.exp_name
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


class MLP(nn.Module):
    """CleanRL's 64-64 tanh network with orthogonal init. The forward calls the layers' functions, not
    the three Linear modules as nn.Sequential would, which costs ~15 us more per call here."""

    def __init__(self, in_dim: int, out_dim: int, out_std: float):
        super().__init__()
        self.l1 = layer_init(nn.Linear(in_dim, 64))
        self.l2 = layer_init(nn.Linear(64, 64))
        self.l3 = layer_init(nn.Linear(64, out_dim), std=out_std)

    def numpy_forward(self):
        """The same forward in numpy, on views of the live weights, for the rollout's batch of one: there
        torch's per-op overhead (~6 us an op on this CPU) is most of the cost, ~35 us against ~8 us."""
        (w1, b1), (w2, b2), (w3, b3) = [
            (layer.weight.detach().numpy().T, layer.bias.detach().numpy())
            for layer in (self.l1, self.l2, self.l3)
        ]
        return lambda x: np.tanh(np.tanh(x @ w1 + b1) @ w2 + b2) @ w3 + b3

    def forward(self, x):
        x = torch.tanh(F.linear(x, self.l1.weight, self.l1.bias))
        x = torch.tanh(F.linear(x, self.l2.weight, self.l2.bias))
        return F.linear(x, self.l3.weight, self.l3.bias)


class Agent(nn.Module):
    """Separate actor and critic as CleanRL's; the head (with its learnable state-independent log-scale,
    where it has one) is a submodule, so the optimizer sees its parameters."""

    def __init__(self, obs_dim: int, head: nn.Module):
        super().__init__()
        self.critic = MLP(obs_dim, 1, 1.0)
        self.actor = MLP(obs_dim, head.n_outputs, 0.01)
        self.head = head


class FlatAdam:
    """torch.optim.Adam and nn.utils.clip_grad_norm_ over a module's parameters kept in one flat buffer.

    Every parameter and its gradient become views into one flat tensor each. Autograd accumulates into an
    existing .grad in place, so backward fills the flat gradient; zeroing, clipping and the Adam step are
    then a few ops on one tensor, instead of torch.optim's bookkeeping and loops over 13 tensors. The
    arithmetic is that of torch's single-tensor Adam and of clip_grad_norm_, op for op (tests/test_train.py
    checks it bit for bit against them); on this CPU it saves ~0.4 ms of a ~1.5 ms minibatch step.
    """

    def __init__(self, module: nn.Module, lr: float, eps: float = 1e-5, betas=(0.9, 0.999)):
        params = list(module.parameters())
        self.param = torch.cat([p.detach().reshape(-1) for p in params])
        self.grad = torch.zeros_like(self.param)
        offset = 0
        for p in params:
            n = p.numel()
            p.data = self.param[offset : offset + n].view_as(p)
            p.grad = self.grad[offset : offset + n].view_as(p)
            offset += n
        self.exp_avg = torch.zeros_like(self.param)
        self.exp_avg_sq = torch.zeros_like(self.param)
        self.lr, self.eps, (self.beta1, self.beta2), self.steps = lr, eps, betas, 0

    def zero_grad(self):
        self.grad.zero_()

    def clip_grad_norm_(self, max_norm: float):
        """grad *= min(max_norm / (||grad|| + 1e-6), 1), the norm taken over all parameters at once."""
        total_norm = torch.linalg.vector_norm(torch.linalg.vector_norm(self.grad).unsqueeze(0))
        self.grad.mul_(torch.clamp(max_norm / (total_norm + 1e-6), max=1.0))

    @torch.no_grad()
    def step(self):
        self.steps += 1
        self.exp_avg.lerp_(self.grad, 1 - self.beta1)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(self.grad, self.grad, value=1 - self.beta2)
        bias_correction1 = 1 - self.beta1 ** float(self.steps)
        bias_correction2 = 1 - self.beta2 ** float(self.steps)
        denom = (self.exp_avg_sq.sqrt() / bias_correction2**0.5).add_(self.eps)
        self.param.addcdiv_(self.exp_avg, denom, value=-self.lr / bias_correction1)


# ----------------------------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------------------------
EPISODE_FIELDS = ["global_step", "return", "length", "aBAR"]
# updates.csv columns: charts/<name> in TensorBoard for the first five, the losses under their tags.
UPDATE_FIELDS = [
    "global_step", "aBAR_rollout", "scale", "action_std", "learning_rate", "SPS", "losses/value_loss",
    "losses/policy_loss", "losses/entropy", "losses/old_approx_kl", "losses/approx_kl", "losses/clipfrac",
    "losses/explained_variance",
]  # fmt: skip


def finite_or_none(value):
    """JSON has no NaN or Infinity (strict parsers reject Python's): non-finite floats become null."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return None if isinstance(value, float) and not np.isfinite(value) else value


# The update's values that a diverging run turns non-finite (explained variance is NaN when the returns
# are constant, and SPS a rate: neither says anything about divergence).
DIVERGENCE_FIELDS = [f for f in UPDATE_FIELDS if f not in ("global_step", "SPS", "losses/explained_variance")]


def write_json_atomic(path: str, data: dict) -> None:
    """Write then rename, so a reader (a sweep, a plot) never sees a half-written file; strict JSON."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(finite_or_none(data), f, indent=2, allow_nan=False)
    os.replace(tmp, path)


def mean_or_none(values):
    return float(np.mean(values)) if len(values) else None


def import_wandb():
    """The wandb module, imported only for --track (an optional extra), or an error that names the fix."""
    try:
        import wandb
    except ImportError as e:
        fix = 'pip install -e ".[wandb]"'
        raise ConfigError(f"--track needs wandb, which does not import ({e}): {fix}") from e
    return wandb


def start_wandb(wandb, args: Args, run_dir: str) -> None:
    """--track: a W&B run named as the run directory, with the Args as its config and the TensorBoard
    scalars synced (also offline, WANDB_MODE=offline)."""
    # CleanRL's sync_tensorboard=True, with the root of the event files named: left to find it, wandb-core
    # gave up only after a 10 s timeout here, at the end of every run.
    wandb.tensorboard.patch(root_logdir=run_dir)
    # No monitor_gym: wandb's patch of gymnasium 1.x's RecordVideo fails when the recorder closes
    # (it reads attributes that RecordVideo no longer has); finish_wandb saves the videos instead.
    wandb.init(project=args.wandb_project_name, entity=args.wandb_entity or None, config=vars(args),
               name=os.path.basename(run_dir), save_code=True)  # fmt: skip


def finish_wandb(wandb, args: Args, run_dir: str, status: str) -> None:
    """End the W&B run, with the videos as files of the run; called once the envs are closed, which
    writes the last video."""
    if args.capture_video:
        wandb.save(os.path.join(run_dir, "videos", "*.mp4"), base_path=run_dir, policy="now")
    wandb.finish(exit_code=0 if status == "complete" else 1)
    wandb.tensorboard.unpatch()  # so that a later run in this process can patch again


def run_dir_for(args: Args) -> str:
    """--logdir/--exp-name when a name is given (the sweep's contract), else a fresh CleanRL-style name."""
    if args.exp_name:
        run_dir = os.path.join(args.logdir, args.exp_name)
        # Any file counts: a run killed before its summary still left CSVs and an event file.
        if os.path.isdir(run_dir) and os.listdir(run_dir):
            raise ConfigError(f"{run_dir} already holds a run: remove it or choose another --exp-name")
        return run_dir
    name = f"{args.env.replace('/', '-')}__{args.policy}__{args.seed}__{int(time.time())}"
    run_dir, suffix = os.path.join(args.logdir, name), 1
    while os.path.exists(run_dir):  # two runs started in the same second
        run_dir, suffix = os.path.join(args.logdir, f"{name}_{suffix}"), suffix + 1
    return run_dir


def make_run_dir(run_dir: str) -> int:
    """Make the run directory and lock it for this process (variants.lock_run_dir); returns the lock's fd."""
    try:
        os.makedirs(run_dir, exist_ok=True)
        return lock_run_dir(run_dir)
    except BlockingIOError:
        raise ConfigError(f"another trainer is writing {run_dir}: wait for it or choose another --exp-name")
    except OSError as e:  # --logdir is a file, read-only, full, ...
        raise ConfigError(f"cannot write the run directory {run_dir} ({e.strerror}): choose another --logdir")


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


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM: a KeyboardInterrupt, so that the run ends as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class StopSignals:
    """SIGINT and SIGTERM (timeout, Slurm, Ray) raise Interrupted, whatever dispositions the process
    inherited: a background job of a non-interactive shell starts with SIGINT ignored. After the first
    signal, or `hold()`, signals wait, so that a second one cannot cut the summary short; leaving the
    block restores the old handlers."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self):
        self.pending, self.holding, self.old = None, False, {}
        if threading.current_thread() is threading.main_thread():  # elsewhere Python allows no handlers
            self.old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def _handle(self, signum, frame):
        if self.holding:
            self.pending = self.pending or signum
        else:
            self.holding = True
            raise Interrupted(signum)

    def hold(self):
        self.holding = True

    def __exit__(self, *exc):
        for s, handler in self.old.items():
            signal.signal(s, handler)
        if self.pending and exc[0] is None:
            raise Interrupted(self.pending)


# ----------------------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------------------
def train(args: Args) -> dict:
    """Run PPO as CleanRL's script does; return the summary that is also written to summary.json.

    A run that does not complete raises (Diverged, Interrupted, the error) after writing its summary."""
    check_args(args)
    batch_size = args.num_envs * args.num_steps
    if batch_size % args.num_minibatches:
        raise ConfigError(
            f"the batch (num_envs * num_steps = {args.num_envs} * {args.num_steps} = {batch_size}) is not "
            f"divisible by --num-minibatches {args.num_minibatches}: choose a divisor of {batch_size}"
        )
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = args.total_timesteps // batch_size
    if num_iterations < 1:
        raise ConfigError(
            f"--total-timesteps {args.total_timesteps} is less than one batch ({batch_size} steps)"
        )
    run_dir = run_dir_for(args)  # checked now, made once the env and the head are known to be good
    wandb = import_wandb() if args.track else None  # before any env is made

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)  # the rollout's action noise (numpy, see below)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.set_num_threads(args.torch_threads)

    video_dir = os.path.join(run_dir, "videos") if args.capture_video else None
    envs = make_envs(args.env, args.num_envs, args.gamma, args.env_backend, video_dir)
    obs_shape = envs.single_observation_space.shape
    act_dim = int(np.prod(envs.single_action_space.shape))
    try:
        head = make_head(args.policy, act_dim, sigma_init=args.sigma_init, k=args.k, d_min=args.d_min)
    except ValueError as e:  # unknown name (the message lists them) or a bad sigma_init / k / d_min
        envs.close()
        raise ConfigError(str(e)) from e
    agent = Agent(int(np.prod(obs_shape)), head)
    optimizer = FlatAdam(agent, lr=args.learning_rate, eps=1e-5)

    try:
        lock = make_run_dir(run_dir)
    except ConfigError:
        envs.close()
        raise
    write_json_atomic(os.path.join(run_dir, "args.json"), vars(args))  # the settings evaluate.py reads
    if wandb is not None:
        start_wandb(wandb, args, run_dir)  # before the writer, whose event files it syncs
    writer = SummaryWriter(run_dir)
    hparams = {**vars(args), "batch_size": batch_size, "minibatch_size": minibatch_size,
               "num_iterations": num_iterations}  # fmt: skip
    writer.add_text(
        "hyperparameters",
        "|param|value|\n|-|-|\n" + "\n".join([f"|{key}|{value}|" for key, value in hparams.items()]),
    )
    # Closed in the finally below, which a with-block would split from the summary it writes.
    episodes_file = open(os.path.join(run_dir, "episodes.csv"), "w", newline="")  # noqa: SIM115
    updates_file = open(os.path.join(run_dir, "updates.csv"), "w", newline="")  # noqa: SIM115
    episodes_csv = csv.DictWriter(episodes_file, EPISODE_FIELDS)
    updates_csv = csv.DictWriter(updates_file, UPDATE_FIELDS)
    episodes_csv.writeheader()
    updates_csv.writeheader()
    episodes, updates = [], []  # rows of the two CSV files, for the summary

    # ALGO Logic: Storage setup, (steps, envs) as CleanRL's, in numpy with torch views of the same memory.
    obs = np.zeros((args.num_steps, args.num_envs) + obs_shape, np.float32)
    samples = np.zeros((args.num_steps, args.num_envs, act_dim), np.float32)
    rewards = np.zeros((args.num_steps, args.num_envs), np.float32)
    dones = np.zeros((args.num_steps, args.num_envs), np.float32)
    b_obs = torch.from_numpy(obs).reshape((-1,) + obs_shape)  # flatten the batch: views, no copies
    b_samples = torch.from_numpy(samples).reshape(-1, act_dim)

    global_step = 0
    start_time = time.time()
    train_seconds = None  # set when the last update is done
    seconds = {"rollout": 0.0, "update": 0.0}  # wall time of the two phases (update includes GAE)
    status = "interrupted"
    extra = {}  # evaluation results

    def summary() -> dict:
        """final_* are means over the episodes (and updates) that end in the last 10% of the steps run."""
        late = 0.9 * global_step
        late_episodes = [e for e in episodes if e["global_step"] > late]
        late_updates = [u for u in updates if u["global_step"] > late]
        return {
            "env": args.env, "policy": args.policy, "seed": args.seed, "sigma_init": args.sigma_init,
            "k": args.k, "d_min": args.d_min, "ent_coef": args.ent_coef,
            "total_timesteps": args.total_timesteps,
            "global_step": global_step,
            "final_return": mean_or_none([e["return"] for e in late_episodes]),
            "final_abar": mean_or_none([e["aBAR"] for e in late_episodes]),
            "final_action_std": mean_or_none([u["action_std"] for u in late_updates]),
            "episodes": len(episodes),
            "sps": int(global_step / max(train_seconds or time.time() - start_time, 1e-9)),
            "status": status, "run_dir": os.path.basename(run_dir), "seconds": dict(seconds),
        }  # fmt: skip

    # Argument validation of torch.distributions costs several ops per call; the heads are tested with it
    # on. The default is global: the finally puts back the caller's.
    validate_args = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(False)
    signals = StopSignals().__enter__()
    try:
        # TRY NOT TO MODIFY: start the game
        next_obs = envs.reset(seed=args.seed)
        next_done = np.zeros(args.num_envs, np.float32)
        for iteration in range(1, num_iterations + 1):
            # Annealing the rate if instructed to do so.
            if args.anneal_lr:
                frac = 1.0 - (iteration - 1.0) / num_iterations
                optimizer.lr = frac * args.learning_rate
            rollout_start = time.perf_counter()

            # ------------------------------------------------------------------ rollout
            # Only the actor's forward and the head's sample per step, both in numpy on the parameters
            # as they are for this rollout (MLP.numpy_forward, Head.numpy_sampler); values and
            # log-probs come batched below.
            actor, draw = agent.actor.numpy_forward(), head.numpy_sampler()
            with torch.inference_mode():
                for step in range(args.num_steps):
                    global_step += args.num_envs
                    obs[step] = next_obs
                    dones[step] = next_done
                    samples[step] = draw(actor(obs[step]), rng)
                    next_obs, reward, terminations, truncations, finished = envs.step(
                        head.env_action(torch.from_numpy(samples[step])).numpy()
                    )
                    # Truncation as CleanRL treats it, kept on purpose (the paper's PPO): done = terminated
                    # or truncated, so a time-limit end is not bootstrapped either (V = 0 after it).
                    next_done = np.logical_or(terminations, truncations).astype(np.float32)
                    rewards[step] = reward
                    for _, episode in finished:
                        row = {"global_step": global_step, "return": float(episode["r"]),
                               "length": int(episode["l"]), "aBAR": episode["abar"]}  # fmt: skip
                        episodes.append(row)
                        episodes_csv.writerow(row)
                        writer.add_scalar("charts/episodic_return", row["return"], global_step)
                        writer.add_scalar("charts/episodic_length", row["length"], global_step)
                        writer.add_scalar("charts/aBAR", row["aBAR"], global_step)
            update_start = time.perf_counter()
            seconds["rollout"] += update_start - rollout_start

            # ------------------------------------------------------------------ batched pass
            # The parameters did not change during the rollout: one pass gives the values and old
            # log-probs a per-step computation would give, plus the rollout's diagnostics.
            with torch.no_grad():
                out = agent.actor(b_obs)
                b_logprobs = head.log_prob(out, b_samples)
                all_values = agent.critic(torch.cat([b_obs, torch.as_tensor(next_obs, dtype=torch.float32)]))
                abar_rollout = at_bound(head.env_action(b_samples)).float().mean().item()
                scale = head.scale(out).mean().item()
                action_std = head.action_std(out).mean().item()
            values = all_values[:batch_size].numpy().reshape(args.num_steps, args.num_envs)
            next_value = all_values[batch_size:].numpy().reshape(args.num_envs)

            # ------------------------------------------------------------------ advantages (GAE)
            # delta_t = r_t + gamma * V(s_{t+1}) * (1 - d_{t+1}) - V(s_t)
            # A_t     = delta_t + gamma * lambda * (1 - d_{t+1}) * A_{t+1}
            # d_{t+1} is the done flag of the step after t (next_done after the last step).
            nextnonterminal = 1.0 - np.concatenate([dones[1:], next_done[None]])
            nextvalues = np.concatenate([values[1:], next_value[None]])
            deltas = rewards + args.gamma * nextvalues * nextnonterminal - values
            advantages = np.zeros_like(rewards)
            lastgaelam = np.zeros(args.num_envs, np.float32)
            for t in reversed(range(args.num_steps)):
                advantages[t] = lastgaelam = (
                    deltas[t] + args.gamma * args.gae_lambda * nextnonterminal[t] * lastgaelam
                )
            returns = advantages + values

            b_advantages = torch.from_numpy(advantages.reshape(-1))
            b_returns = torch.from_numpy(returns.reshape(-1))
            b_values = torch.from_numpy(values.reshape(-1))

            # ------------------------------------------------------------------ update
            b_inds = np.arange(batch_size)
            ratios = []  # every minibatch's ratio, for clipfrac after the update
            for epoch in range(args.update_epochs):
                np.random.shuffle(b_inds)
                # One gather per epoch, then each minibatch is a slice: the same rows as CleanRL's
                # b_x[mb_inds], at one index op per tensor and epoch instead of per minibatch.
                perm = torch.from_numpy(b_inds)
                e_obs, e_samples, e_logprobs = b_obs[perm], b_samples[perm], b_logprobs[perm]
                e_advantages, e_returns, e_values = b_advantages[perm], b_returns[perm], b_values[perm]
                for start in range(0, batch_size, minibatch_size):
                    mb = slice(start, start + minibatch_size)
                    out = agent.actor(e_obs[mb])
                    newlogprob = head.log_prob(out, e_samples[mb])
                    # With ent_coef 0 (the default) the entropy term of the loss is exactly 0 and only the
                    # last minibatch's value is logged (as CleanRL logs it): compute it there alone.
                    if args.ent_coef != 0:
                        entropy = head.entropy(out)
                    elif start + minibatch_size == batch_size:
                        with torch.no_grad():
                            entropy = head.entropy(out)
                    else:
                        entropy = torch.zeros(())
                    newvalue = agent.critic(e_obs[mb])
                    logratio = newlogprob - e_logprobs[mb]
                    ratio = logratio.exp()
                    ratios.append(ratio.detach())

                    mb_advantages = e_advantages[mb]
                    if args.norm_adv:
                        mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)

                    # Policy loss
                    pg_loss1 = -mb_advantages * ratio
                    pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
                    pg_loss = torch.max(pg_loss1, pg_loss2).mean()

                    # Value loss
                    newvalue = newvalue.view(-1)
                    mb_returns = e_returns[mb]
                    if args.clip_vloss:
                        mb_values = e_values[mb]
                        v_loss_unclipped = (newvalue - mb_returns) ** 2
                        v_clipped = mb_values + torch.clamp(
                            newvalue - mb_values, -args.clip_coef, args.clip_coef
                        )
                        v_loss_clipped = (v_clipped - mb_returns) ** 2
                        v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
                    else:
                        v_loss = 0.5 * ((newvalue - mb_returns) ** 2).mean()

                    entropy_loss = entropy.mean()
                    loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

                    optimizer.zero_grad()
                    loss.backward()
                    optimizer.clip_grad_norm_(args.max_grad_norm)
                    optimizer.step()

                # calculate approx_kl http://joschu.net/blog/kl-approx.html
                # CleanRL computes it in every minibatch but only uses the epoch's last one (target_kl, logs).
                with torch.no_grad():
                    old_approx_kl = (-logratio).mean()
                    approx_kl = ((ratio - 1) - logratio).mean()
                if args.target_kl is not None and approx_kl > args.target_kl:
                    break
            # CleanRL's mean of the per-minibatch clip fractions (the minibatches have equal sizes).
            clipfrac = ((torch.stack(ratios) - 1.0).abs() > args.clip_coef).float().mean()

            seconds["update"] += time.perf_counter() - update_start
            var_y = np.var(returns)
            explained_var = np.nan if var_y == 0 else 1 - np.var(returns - values) / var_y

            # TRY NOT TO MODIFY: record rewards for plotting purposes
            sps = int(global_step / (time.time() - start_time))
            row = {
                "global_step": global_step, "aBAR_rollout": abar_rollout, "scale": scale,
                "action_std": action_std,
                "learning_rate": optimizer.lr, "SPS": sps,
                "losses/value_loss": v_loss.item(), "losses/policy_loss": pg_loss.item(),
                "losses/entropy": entropy_loss.item(), "losses/old_approx_kl": old_approx_kl.item(),
                "losses/approx_kl": approx_kl.item(), "losses/clipfrac": clipfrac.item(),
                "losses/explained_variance": float(explained_var),
            }  # fmt: skip
            updates.append(row)
            updates_csv.writerow(row)
            for key in UPDATE_FIELDS[1:]:
                writer.add_scalar(
                    key if key.startswith("losses/") else f"charts/{key}", row[key], global_step
                )
            episodes_file.flush()
            updates_file.flush()
            check_finite(iteration, global_step, args, samples, obs, rewards, row, optimizer.param)
            recent = mean_or_none([e["return"] for e in episodes[-10:]])
            print(
                f"[{args.policy} {args.env} seed {args.seed}] "
                f"step {global_step:>8}/{num_iterations * batch_size} "
                f"| {sps:>5} SPS | return(last 10) "
                f"{'   n/a' if recent is None else f'{recent:8.1f}'} | aBAR {abar_rollout:.3f} "
                f"| scale {scale:.3f} | action std {action_std:.3f}",
                flush=True,
            )

        train_seconds = time.time() - start_time
        if args.save_model:
            model_path = os.path.join(run_dir, "agent.cleanrl_model")
            torch.save(agent.state_dict(), model_path)
            rms = envs.obs_rms(0)  # the statistics are per env: env 0's, as --eval-episodes uses
            np.savez(os.path.join(run_dir, "obs_rms.npz"), mean=rms.mean, var=rms.var, count=rms.count)
            print(f"model saved to {model_path}")
        if args.eval_episodes > 0:
            # evaluate.py's function, which `evaluate.py RUN_DIR` runs with the same seeds; imported here
            # because evaluate.py imports this module.
            from evaluate import EVAL_SEED_OFFSET, run_episodes

            eval_returns, eval_abars = run_episodes(
                make_env(args.env, args.gamma)(), agent, envs.obs_rms(0), args.eval_episodes,
                args.seed + EVAL_SEED_OFFSET,
            )
            for idx, episodic_return in enumerate(eval_returns):
                writer.add_scalar("eval/episodic_return", episodic_return, idx)
            extra.update(eval_return=float(np.mean(eval_returns)), eval_abar=float(np.mean(eval_abars)))
            print(
                f"eval: mean return {extra['eval_return']:.1f} "
                f"over {args.eval_episodes} deterministic episodes"
            )
        status = "complete"
    except Diverged as e:
        status, extra["diverged"] = "diverged", e.where
        raise
    except KeyboardInterrupt as e:  # Ctrl-C, SIGTERM (Interrupted), or a KeyboardInterrupt from the env
        extra["signal"] = signal.Signals(getattr(e, "signum", signal.SIGINT)).name
        raise
    except Exception as e:
        status, extra["error"] = "failed", f"{type(e).__name__}: {e}"
        raise
    finally:
        # Written on success, signals and errors alike; an exception then propagates unchanged.
        signals.hold()
        result = {**summary(), **extra}
        write_json_atomic(os.path.join(run_dir, "summary.json"), result)
        episodes_file.close()
        updates_file.close()
        writer.close()
        envs.close()
        if wandb is not None:
            finish_wandb(wandb, args, run_dir, status)
        os.close(lock)  # unlocks: the run directory is now safe to move
        torch.distributions.Distribution.set_default_validate_args(validate_args)
        signals.__exit__(*sys.exc_info())
    return result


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


if __name__ == "__main__":
    cli_args = parse_args()
    try:
        train(cli_args)
    except (ConfigError, Diverged) as e:  # bad input, or a diverged run: say what to fix, without a traceback
        sys.exit(f"error: {e}")
    except KeyboardInterrupt as e:  # summary.json already says "interrupted"; the shell's code for the signal
        sys.exit(128 + getattr(e, "signum", signal.SIGINT))
