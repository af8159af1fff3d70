"""The run record: what a training run leaves in its directory, written by the trainer (ppo_continuous.py)
and read by the sweep (tgppo/sweep.py), the plots (plots/) and tgppo/evaluate.py. Its format is defined
here, once; so is the code that writes it (RunLog, the signals that cannot cut it short, W&B) and reads it
(read_summary, incomplete_reason, provenance_differences).

A run directory, `--logdir/<run>/` (run_dir_for: `--exp-name`, or `<env>__<policy>__<seed>__<time>`), holds:

- `.lock` (LOCK_FILE): a live trainer holds an flock on it (lock_run_dir), so that a sweep never moves the
  directory away from under it; the kernel drops the lock when the trainer dies, however it dies.
- `args.json` (ARGS_FILE): every flag of the run (the trainer's Args), written when it starts: what
  evaluate.py reads.
- TensorBoard events: `charts/episodic_return`, `charts/episodic_length` and `charts/aBAR` per finished
  episode; per update `charts/<name>` for aBAR_rollout, scale (the distribution's scale after any
  adjustment), action_std (std of the env action), learning_rate and SPS, and CleanRL's `losses/*`;
  `eval/episodic_return` per --eval-episodes episode; the hyperparameters as text.
- `episodes.csv` (EPISODES_FILE): a row per finished episode, EPISODE_FIELDS: global_step, return, length,
  aBAR (the fraction of the episode's action components with |a| > 0.99).
- `updates.csv` (UPDATES_FILE): a row per update, UPDATE_FIELDS (the TensorBoard scalars of the update).
  Both CSVs are flushed every update.
- `summary.json` (SUMMARY_FILE): written when the run ends, on success, signals and errors alike,
  atomically and as strict JSON (`null`, never `NaN`: write_json_atomic). See below.
- with --save-model: `agent.cleanrl_model` (MODEL_FILE, the agent's state_dict) and `obs_rms.npz`
  (OBS_RMS_FILE: mean, var and count of env 0's observation statistics); with --capture-video:
  `videos/*.mp4`; after `evaluate.py RUN_DIR`: `eval.json` (EVAL_FILE).

summary.json's fields (RunLog.summary):

- the settings that make the run a seed of one cell: SETTINGS (env, policy, seed, total_timesteps,
  sigma_init, ent_coef) and every registered head's own hyperparameters, whichever head ran
  (policies.head_hyperparameters: k, d_min; a cell counts only its head's, and read_summary gives a
  summary older than one of them that one at its default);
- global_step (the steps run), episodes (how many ended), and the results the plots read (RESULTS):
  final_return, final_abar, final_action_std, the means over the episodes (and updates) that end in the
  last 10% of the steps run, `null` if none did;
- sps: the seed's steps over its process's training time (in a pack every seed's is its process's rate
  divided among its seeds, so the process's rate is their sum); seconds: the wall time of the rollouts
  (`rollout`), of their env steps (`env`) and of the updates (`update`, GAE included), a packed run's its
  process's; num_seeds and first_seed: the pack it trained in (1 and its own seed for a lone run);
  run_dir: the directory's name, relative to --logdir;
- provenance (provenance()): python; packages, the versions of PROVENANCE_PACKAGES (envpool's too with
  that backend; `null`: not installed); commit, the checkout's, and dirty, whether tracked files had
  changes (both `null` outside a checkout); cpu (cpu_model) and blas (blas_libraries), the machine's;
- status, one of STATUSES: `complete` (every update ran, nothing went non-finite), `diverged` (an update
  produced a non-finite action, observation, reward, loss, scale or parameter: the run stopped there, and
  `diverged` says {quantity, update, global_step}), `interrupted` (SIGINT or SIGTERM: `signal` says
  which) or `failed` (an error: `error` says which, as `Type: message`);
- with --eval-episodes: eval_return and eval_abar, the means over that many deterministic episodes from
  the run's seed + 10,000 (ppo_continuous.EVAL_SEED_OFFSET; `evaluate.py RUN_DIR` gives the same).

A run is done for its cell when incomplete_reason returns None: the sweep skips only such runs (and,
unless told otherwise, only those whose provenance_differences from its own environment are none), and
the plots use only them (and show diverged ones as such). A sweep's --logdir holds its runs' directories,
`logs/` and `aside/` (ASIDE_DIR: the runs it redoes, moved there, never deleted; the plots skip it).
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import functools
import importlib.metadata
import json
import os
import platform
import re
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from policies import HEADS, head_hyperparameters

if TYPE_CHECKING:
    from ppo_continuous import Args


class ConfigError(ValueError):
    """Bad input (flags, env id, action space, a run directory): the message names the fix; the CLIs print
    it alone."""


# ----------------------------------------------------------------------------------------------------
# A run directory
# ----------------------------------------------------------------------------------------------------
LOCK_FILE, ARGS_FILE, SUMMARY_FILE = ".lock", "args.json", "summary.json"
EPISODES_FILE, UPDATES_FILE = "episodes.csv", "updates.csv"
MODEL_FILE, OBS_RMS_FILE, EVAL_FILE = "agent.cleanrl_model", "obs_rms.npz", "eval.json"
# Where the sweep keeps the directories of runs it redoes, under its logdir; the plots skip it.
ASIDE_DIR = "aside"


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
    """Make the run directory and lock it for this process (lock_run_dir); returns the lock's fd."""
    try:
        os.makedirs(run_dir, exist_ok=True)
        return lock_run_dir(run_dir)
    except BlockingIOError:
        raise ConfigError(f"another trainer is writing {run_dir}: wait for it or choose another --exp-name")
    except OSError as e:  # --logdir is a file, read-only, full, ...
        raise ConfigError(f"cannot write the run directory {run_dir} ({e.strerror}): choose another --logdir")


def lock_run_dir(run_dir) -> int:
    """Lock the run directory for this process; OSError (BlockingIOError: another holds it) if not."""
    fd = os.open(os.path.join(run_dir, LOCK_FILE), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise
    return fd


# ----------------------------------------------------------------------------------------------------
# Fields
# ----------------------------------------------------------------------------------------------------
EPISODE_FIELDS = ["global_step", "return", "length", "aBAR"]
# updates.csv columns: charts/<name> in TensorBoard for the first five, the losses under their tags.
UPDATE_FIELDS = [
    "global_step", "aBAR_rollout", "scale", "action_std", "learning_rate", "SPS", "losses/value_loss",
    "losses/policy_loss", "losses/entropy", "losses/old_approx_kl", "losses/approx_kl", "losses/clipfrac",
    "losses/explained_variance",
]  # fmt: skip
# The update's values that a diverging run turns non-finite (explained variance is NaN when the returns
# are constant, and SPS a rate: neither says anything about divergence).
DIVERGENCE_FIELDS = [f for f in UPDATE_FIELDS if f not in ("global_step", "SPS", "losses/explained_variance")]

STATUSES = ("complete", "diverged", "interrupted", "failed")
# The settings every summary holds, with their JSON types; its head's own hyperparameters (numbers) join
# them where present (read_summary).
SETTINGS = {
    "env": str, "policy": str, "seed": int, "total_timesteps": int, "sigma_init": float, "ent_coef": float,
}  # fmt: skip
# What the plots read from a complete run (None: no episode ended in the last 10% of the steps).
RESULTS = ("final_return", "final_abar", "final_action_std")


def finite_or_none(value):
    """JSON has no NaN or Infinity (strict parsers reject Python's): non-finite floats become null."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    return None if isinstance(value, float) and not np.isfinite(value) else value


def write_json_atomic(path: str, data: dict) -> None:
    """Write then rename, so a reader (a sweep, a plot) never sees a half-written file; strict JSON."""
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(finite_or_none(data), f, indent=2, allow_nan=False)
    os.replace(tmp, path)


def mean_or_none(values):
    return float(np.mean(values)) if len(values) else None


# ----------------------------------------------------------------------------------------------------
# Reading a summary: "complete"
# ----------------------------------------------------------------------------------------------------
class BadSummary(ValueError):
    """summary.json is missing, not JSON, not an object, or lacks a setting: the message says which."""


def _is(value, kind) -> bool:
    if isinstance(value, bool):  # JSON true is not a seed
        return False
    return isinstance(value, (int, float)) if kind is float else isinstance(value, kind)


def read_summary(run_dir) -> dict:
    """The run's summary.json, with every setting (SETTINGS) present and of its type, or BadSummary. The
    hyperparameters its head declares (policies.Head.hyperparameters) are numbers where present; one it
    lacks, as a run older than the hyperparameter does, is added at its default (as the plots read it:
    variants.own_hyperparameters). Other heads' are not the run's settings and are left as they are."""
    path = Path(run_dir) / SUMMARY_FILE
    try:
        summary = json.loads(path.read_text())
    except FileNotFoundError:
        raise BadSummary("no summary.json") from None
    except (OSError, ValueError) as e:  # unreadable, or not JSON (a half-written copy, a stray edit)
        raise BadSummary(f"unreadable summary.json ({type(e).__name__}: {e})") from None
    if not isinstance(summary, dict):
        raise BadSummary(f"summary.json holds a {type(summary).__name__}, not an object")
    bad = [key for key, kind in SETTINGS.items() if not _is(summary.get(key), kind)]
    head = HEADS.get(summary["policy"]) if not bad else None  # none for a head not registered here
    own = head.hyperparameters if head else {}
    bad += [key for key in own if key in summary and not _is(summary[key], float)]
    if bad:
        raise BadSummary(f"summary.json lacks (or mistypes) {', '.join(bad)}")
    return {**{key: hp.default for key, hp in own.items()}, **summary}


def same_setting(a, b) -> bool:
    # Floats as the sweep passes and names them (`:g`), so that a value and its printed form agree.
    if a is not None and b is not None and (isinstance(a, float) or isinstance(b, float)):
        return f"{float(a):g}" == f"{float(b):g}"
    return a == b


def incomplete_reason(summary: dict, expected: dict | None = None) -> str | None:
    """None when the run is complete (for the cell whose `expected` settings are given), else why not."""
    status = summary.get("status")
    if status != "complete":
        return f"status {status!r}"
    if not (_is(summary.get("global_step"), int) and summary["global_step"] > 0):
        return "no global_step"
    for key in RESULTS:
        if key not in summary or not (summary[key] is None or _is(summary[key], float)):
            return f"no {key}"
    for key, value in (expected or {}).items():
        if not same_setting(summary.get(key), value):
            return f"{key} {summary.get(key)!r}, not {value!r}"
    return None


# ----------------------------------------------------------------------------------------------------
# Provenance
# ----------------------------------------------------------------------------------------------------
# What makes two environments give other numbers: Python, these packages' versions (envpool's too where
# a run recorded it, for its backend), and a tree with uncommitted changes (the code that ran is not
# known). The commit is left out (most commits change no figure), and so is anything else a summary's
# provenance may hold (the machine's cpu or blas, say): provenance_differences.
PROVENANCE_PACKAGES = ("torch", "numpy", "scipy", "gymnasium", "mujoco")


@functools.cache
def provenance(backend: str) -> dict:
    """What produced a run, in its summary: Python, the versions of the packages its numbers depend on
    (envpool's too for that backend) and this checkout's commit, with whether tracked files had changes;
    nothing of the machine. plots/table1.py says when a table mixes environments."""
    names = PROVENANCE_PACKAGES + (("envpool",) if backend == "envpool" else ())
    packages = {}
    for name in names:
        try:
            packages[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            packages[name] = None
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        git = ["git", "-C", here]
        commit = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                                check=True).stdout.strip()  # fmt: skip
        status = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                text=True, timeout=10, check=True).stdout  # fmt: skip
        dirty = bool(status.strip())
    except (OSError, subprocess.SubprocessError):  # no git, or not a checkout (an installed copy)
        commit = dirty = None
    return {"python": platform.python_version(), "packages": packages, "commit": commit, "dirty": dirty,
            "cpu": cpu_model(), "blas": blas_libraries()}  # fmt: skip


def cpu_model(cpuinfo: str | None = None) -> str | None:
    """The CPU: its model name and, from /proc/cpuinfo, its family, model, stepping and widest vector
    instructions (`AMD EPYC (family 23 model 1 stepping 2, avx2)`). A run reproduces to the bit only on the
    same CPU: the BLAS and MuJoCo pick their kernels by its microarchitecture and instructions, which a
    virtual machine's model name ("AMD EPYC") does not tell apart. The sweep does not count it as a
    difference; Table 1 lists it."""
    if cpuinfo is None:
        try:
            with open("/proc/cpuinfo") as f:
                cpuinfo = f.read()
        except OSError:
            return platform.processor() or None
    fields = {}
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if not key.strip() and fields:
            break  # the first processor's block is the machine's
        fields.setdefault(key.strip(), value.strip())
    name = fields.get("model name")
    if not name:
        return platform.processor() or None
    keys = {"family": "cpu family", "model": "model", "stepping": "stepping"}
    ids = " ".join(f"{k} {fields[key]}" for k, key in keys.items() if fields.get(key))
    flags = set(fields.get("flags", "").split())
    widest = next((isa for isa in ("avx512f", "avx2", "avx", "sse4_2") if isa in flags), "")
    details = ", ".join(part for part in (ids, widest) if part)
    return f"{name} ({details})" if details else name


def blas_libraries() -> dict:
    """The BLAS that torch and numpy were built with, as they report it (e.g. torch: MKL 2024.2)."""
    config = torch.__config__.show()
    mkl = re.search(r"Math Kernel Library Version ([\w.]+)", config)
    torch_blas = f"MKL {mkl.group(1)}" if mkl else ("OpenBLAS" if "OpenBLAS" in config else None)
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        numpy_blas = f"{blas.get('name')} {blas.get('version')}"
    except (KeyError, TypeError, ValueError):
        numpy_blas = None
    return {"torch": torch_blas, "numpy": numpy_blas}


def provenance_differences(recorded, here: dict) -> list[str]:
    """How a run's provenance (its summary's `provenance`) differs from `here`'s, the environment the
    trainer would run in now, as `mujoco 3.1.6 (here 2.3.7)`, `dirty tree`, ...; [] when it does not."""
    if not isinstance(recorded, dict):
        return ["no provenance recorded"]

    def shown(value):
        return "not installed" if value is None else str(value)

    out = []
    if recorded.get("python") != here.get("python"):
        out.append(f"python {shown(recorded.get('python'))} (here {shown(here.get('python'))})")
    packages = recorded.get("packages") if isinstance(recorded.get("packages"), dict) else {}
    for name in PROVENANCE_PACKAGES + tuple(n for n in ("envpool",) if n in packages):
        if name not in packages:
            out.append(f"{name} not recorded (here {shown(here['packages'].get(name))})")
        elif packages[name] != here["packages"].get(name):
            out.append(f"{name} {shown(packages[name])} (here {shown(here['packages'].get(name))})")
    if recorded.get("dirty") is True:
        out.append("dirty tree")
    return out


# ----------------------------------------------------------------------------------------------------
# Signals, W&B, the logs
# ----------------------------------------------------------------------------------------------------
class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM: a KeyboardInterrupt, so that the run ends as on Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class StopSignals:
    """SIGINT and SIGTERM (timeout, Slurm, Ray) raise Interrupted, whatever dispositions the process
    inherited: a background job of a non-interactive shell starts with SIGINT ignored. After the first
    signal, or `hold()`, signals wait, so that a second one cannot cut the summary short; leaving the
    block restores the old handlers. Inside `deferred()` (the writes to a run's logs) a signal waits for
    the block's end."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)
    active = None  # the instance whose handlers are installed, for deferred()

    def __enter__(self):
        self.pending, self.holding, self.old = None, False, {}
        if threading.current_thread() is threading.main_thread():  # elsewhere Python allows no handlers
            self.old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
            StopSignals.active = self
        return self

    @staticmethod
    @contextlib.contextmanager
    def deferred():
        """A block that a signal does not cut: it interrupts at the block's end. TensorBoard's writer
        hands events to its thread through a queue.Queue, whose Python-level locking an exception
        raised inside a put can leave inconsistent; the writer's close() then waited forever (seen
        here: SIGTERM right after a run's first update, about one time in ten)."""
        signals = StopSignals.active
        if signals is None or signals.holding:
            yield
            return
        signals.holding = True
        try:
            yield
        finally:
            signals.holding = False
            if signals.pending:
                signals.holding, signum, signals.pending = True, signals.pending, None
                raise Interrupted(signum)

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
        if StopSignals.active is self:
            StopSignals.active = None
        if self.pending and exc[0] is None:
            raise Interrupted(self.pending)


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


class RunLog:
    """One run's record in its directory under --logdir (a packed run has one per seed): the lock, args.json,
    TensorBoard events, episodes.csv and updates.csv (flushed every update), W&B (--track) and, at close(),
    summary.json, written on success, signals and errors alike (the module's docstring has the format)."""

    def __init__(self, args: Args, run_dir: str, wandb, hparams: dict, first_seed: int | None = None):
        self.args, self.run_dir, self.wandb = args, run_dir, wandb
        self.first_seed = args.seed if first_seed is None else first_seed  # of the pack it trained in
        self.lock = make_run_dir(run_dir)
        write_json_atomic(os.path.join(run_dir, ARGS_FILE), vars(args))  # the settings evaluate.py reads
        if wandb is not None:
            start_wandb(wandb, args, run_dir)  # before the writer, whose event files it syncs
        # Imported here: only a trainer writes events, and the sweep and the plots, which read the record,
        # are spared TensorBoard's import (~0.3 s).
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(run_dir)
        self.writer.add_text(
            "hyperparameters",
            "|param|value|\n|-|-|\n" + "\n".join([f"|{key}|{value}|" for key, value in hparams.items()]),
        )
        # Closed in close(), which a with-block would split from the summary it writes.
        self.episodes_file = open(os.path.join(run_dir, EPISODES_FILE), "w", newline="")  # noqa: SIM115
        self.updates_file = open(os.path.join(run_dir, UPDATES_FILE), "w", newline="")  # noqa: SIM115
        self.episodes_csv = csv.DictWriter(self.episodes_file, EPISODE_FIELDS)
        self.updates_csv = csv.DictWriter(self.updates_file, UPDATE_FIELDS)
        self.episodes_csv.writeheader()
        self.updates_csv.writeheader()
        self.episodes, self.updates = [], []  # rows of the two CSV files, for the summary
        self.global_step, self.start_time, self.train_seconds = 0, time.time(), None
        # wall time of the two phases (update includes GAE), and of the rollout's env steps
        self.seconds = {"rollout": 0.0, "env": 0.0, "update": 0.0}
        self.status, self.extra = "interrupted", {}  # extra: evaluation results, the divergence, the error
        self.provenance = provenance(args.env_backend)  # now, so that close() runs no subprocess

    def episode(self, stats: dict) -> None:
        """An episode that ended now: the vector env's statistics {"r": return, "l": length, "abar": aBAR}."""
        row = {"global_step": self.global_step, "return": float(stats["r"]), "length": int(stats["l"]),
               "aBAR": float(stats["abar"])}  # fmt: skip
        with StopSignals.deferred():
            self.episodes.append(row)
            self.episodes_csv.writerow(row)
            for key, tag in [("return", "episodic_return"), ("length", "episodic_length"), ("aBAR", "aBAR")]:
                self.writer.add_scalar(f"charts/{tag}", row[key], row["global_step"])

    def update(self, row: dict) -> None:
        with StopSignals.deferred():
            self.updates.append(row)
            self.updates_csv.writerow(row)
            for key in UPDATE_FIELDS[1:]:
                tag = key if key.startswith("losses/") else f"charts/{key}"
                self.writer.add_scalar(tag, row[key], row["global_step"])
            self.episodes_file.flush()
            self.updates_file.flush()

    def summary(self) -> dict:
        """final_* are means over the episodes (and updates) that end in the last 10% of the steps run."""
        args, global_step = self.args, self.global_step
        late = 0.9 * global_step
        late_episodes = [e for e in self.episodes if e["global_step"] > late]
        late_updates = [u for u in self.updates if u["global_step"] > late]
        seconds = self.train_seconds or time.time() - self.start_time
        return {
            "env": args.env, "policy": args.policy, "seed": args.seed, "sigma_init": args.sigma_init,
            **head_hyperparameters(args), "ent_coef": args.ent_coef,
            "total_timesteps": args.total_timesteps,
            "global_step": global_step,
            "final_return": mean_or_none([e["return"] for e in late_episodes]),
            "final_abar": mean_or_none([e["aBAR"] for e in late_episodes]),
            "final_action_std": mean_or_none([u["action_std"] for u in late_updates]),
            "episodes": len(self.episodes),
            # the seed's steps over its process's time: a pack's seeds share the process, so its SPS is the sum
            "sps": int(global_step / max(seconds, 1e-9)),
            "num_seeds": args.num_seeds, "first_seed": self.first_seed,
            "status": self.status, "run_dir": os.path.basename(self.run_dir), "seconds": dict(self.seconds),
            "provenance": self.provenance, **self.extra,
        }  # fmt: skip

    def close(self) -> dict:
        """Write summary.json (once) and release everything; returns the summary."""
        if self.lock is None:
            return self.result
        self.result = self.summary()
        write_json_atomic(os.path.join(self.run_dir, SUMMARY_FILE), self.result)
        self.episodes_file.close()
        self.updates_file.close()
        self.writer.close()
        if self.wandb is not None:
            finish_wandb(self.wandb, self.args, self.run_dir, self.status)
        os.close(self.lock)  # unlocks: the run directory is now safe to move
        self.lock = None
        return self.result
