"""Run a grid of ppo_continuous.py trainings: env x method/variant x seed (run_sweep.sh).

    bash run_sweep.sh table1 -j 2              # the paper's Table 1, sigma_init 0.5
    bash run_sweep.sh ablation-k --dry-run     # list the runs and their count
    bash run_sweep.sh table1 --envs Hopper-v4 --seeds 1-3 -- --num-steps 128
    bash run_sweep.sh bias --methods gentmax   # a method: a head (--policy) plus settings
    bash run_sweep.sh table1 --backend ray --address HEAD:6379 --logdir /shared/runs
    bash run_sweep.sh table1 --pack 1 -j 2     # one trainer process per seed

Each run (one seed) has its own directory LOGDIR/<env>__<variant>__s<seed>, named only
by its settings, so rerunning a sweep skips what is complete, or diverged (a result; unless
--redo-diverged), with its settings and this environment's provenance (unless --accept-provenance),
and redoes anything else (run_state), keeping the old directory in LOGDIR/aside/. One trainer
process trains up to --pack consecutive seeds of a cell (`--seed 1 --num-seeds 5`), still
one directory and one result per seed; --pack 1 gives every run a process of its own.
Arguments after `--` go to every trainer call and into the run names. The trainers run
as child processes here (the local backend) or in Ray tasks on a cluster (--backend ray,
`pip install -e ".[ray]"`), which run each the same way on the node Ray picks.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import ctypes
import functools
import importlib.metadata
import importlib.util
import itertools
import os
import re
import shlex
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from policies import HEADS, hyperparameters
from tgppo.runlog import (
    ASIDE_DIR,
    BadSummary,
    cpu_model,
    incomplete_reason,
    lock_run_dir,
    provenance,
    provenance_differences,
    read_summary,
    same_setting,
)
from tgppo.variants import METHODS, SIGMA_INIT, TABLE1_METHODS, own_hyperparameters, variant_name

ROOT = Path(__file__).resolve().parents[1]  # the checkout (or site-packages): ppo_continuous.py's directory
DEFAULT_TIMESTEPS = 1_000_000  # CleanRL's ppo_continuous_action default; the paper gives no budget
TRAINER_ENV_VAR = "TGPPO_TRAINER"  # lets tests (or a cluster wrapper) swap the trainer command
GRACE_SECONDS = 15.0  # after Ctrl-C, time a trainer gets to write its "interrupted" summary
# Seeds per trainer process. 5 divides every preset's seeds (10 MuJoCo, 5 high-dim), so no pack is a
# ragged remainder (8 would make 8 + 2); it shares a process's start-up (and whatever else the trainer
# does once for all its seeds) among 5 seeds, while table1 still makes 96 processes, enough to keep
# a 96-CPU cluster busy; a crash or kill of a process costs at most 5 seeds' progress.
DEFAULT_PACK = 5


# --------------------------------------------------------------------------- tasks


def note(msg: str) -> None:
    # Notes about task choices go to stderr, so --dry-run's stdout is only the runs.
    print(msg, file=sys.stderr)


def pusher_id(log=note) -> str:
    """Pusher-v4 where it runs, else Pusher-v5: Gymnasium refuses Pusher-v4 on mujoco >= 3
    (Gymnasium issue 950: its model XML no longer loads the same), while the other v4
    tasks still run on mujoco 3+."""
    try:
        version = importlib.metadata.version("mujoco")
    except importlib.metadata.PackageNotFoundError:
        log("note: mujoco is not installed; using Pusher-v4 as in the paper")
        return "Pusher-v4"
    if int(version.split(".")[0]) < 3:
        log(f"note: mujoco {version} < 3, so Pusher-v4 as in the paper")
        return "Pusher-v4"
    log(f"note: mujoco {version} >= 3 cannot run Pusher-v4 (Gymnasium issue 950); using Pusher-v5")
    return "Pusher-v5"


def mujoco_tasks(log=note) -> list[str]:
    # The paper's eight MuJoCo tasks, version v4 (Experimental Setup).
    return [
        "HalfCheetah-v4",
        "Walker2d-v4",
        "Ant-v4",
        "Hopper-v4",
        "Humanoid-v4",
        "Swimmer-v4",
        pusher_id(log),
        "Reacher-v4",
    ]


def installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def highdim_tasks(log=note) -> list[str]:
    """DMC dog tasks (shimmy's gymnasium ids) always; HumanoidBench tasks only where
    humanoid_bench is importable, since it is not on PyPI (install it from its repo)."""
    tasks = ["dm_control/dog-walk-v0", "dm_control/dog-run-v0"]
    if not (installed("shimmy") and installed("dm_control")):
        log(
            "warning: the dm_control/ tasks need `pip install -e '.[dmc]'` (dm-control and shimmy);"
            " their runs will fail until then"
        )
    if installed("humanoid_bench"):
        tasks += ["h1hand-walk-v0", "h1hand-reach-v0"]
    else:
        log("note: humanoid_bench is not installed; leaving out h1hand-walk-v0 and h1hand-reach-v0")
    return tasks


# --------------------------------------------------------------------------- presets


@dataclass
class Preset:
    tasks: object  # callable(log) -> list of env ids, resolved only when the preset is used
    methods: Sequence[str]  # method slugs (variants.METHODS)
    seeds: list[int]
    sigma_inits: list[float] = field(default_factory=lambda: [SIGMA_INIT])
    # Values of heads' own hyperparameters (policies.Hyperparameter) by name, each an axis of the grid for the
    # heads that declare it; a hyperparameter not named here stays at its default.
    grid: dict[str, list[float]] = field(default_factory=dict)


TEN_SEEDS = list(range(1, 11))  # MuJoCo results average 10 seeds, high-dim ones 5

PRESETS: dict[str, Preset] = {
    # Table 1's methods are the heads that say so (in_table1), read from the registry when the preset is used.
    "table1": Preset(mujoco_tasks, TABLE1_METHODS, TEN_SEEDS),
    # Beta's std cannot exceed 0.5 for alpha, beta > 1, so the paper drops it here (max_sigma_init, expand).
    "table1-sigma1": Preset(mujoco_tasks, TABLE1_METHODS, TEN_SEEDS, sigma_inits=[1.0]),
    "bias": Preset(mujoco_tasks, ["gaussian", "gentmax", "gbounds"], TEN_SEEDS),
    "ablation-dmin": Preset(
        mujoco_tasks, ["sa-tgaussian"], TEN_SEEDS, grid={"d_min": [0.001, 0.01, 0.1, 0.5, 2.0]}
    ),
    "ablation-k": Preset(mujoco_tasks, ["sa-tgaussian"], TEN_SEEDS, grid={"k": [1.0, 2.0, 3.0, 4.0]}),
    "highdim": Preset(highdim_tasks, ["gaussian", "tgaussian", "sa-tgaussian"], list(range(1, 6))),
}


def flag_of(name: str) -> str:
    """A hyperparameter's trainer flag, `d_min` -> `--d-min`."""
    return "--" + name.replace("_", "-")


def grid_option(name: str) -> str:
    """The sweep's option for a hyperparameter's values, `d_min` -> `--d-mins`."""
    return flag_of(name) + "s"


# --------------------------------------------------------------------------- runs


def cell_flags() -> dict[str, str]:
    """Trainer flags that make a run's cell (the heads' hyperparameters too): the sweep sets them, and says
    which of its options does instead."""
    return {
        "--env": "--envs", "--policy": "--methods", "--seed": "--seeds",
        "--total-timesteps": "--total-timesteps", "--sigma-init": "--sigma-inits",
        **{flag_of(name): grid_option(name) for name in hyperparameters()},
        "--ent-coef": "--methods (gentmax is gaussian with ent_coef 0.01)",
        "--logdir": "--logdir", "--exp-name": "nothing: the sweep names every run",
    }  # fmt: skip


NAMEABLE = re.compile(r"--[a-z][a-z0-9-]*")
NAMEABLE_VALUE = re.compile(r"[A-Za-z0-9.+-]+")


def passthrough_names(extra: list[str]) -> tuple[str, ...]:
    """The run-name parts of the arguments after `--`, sorted by flag (`--num-steps 128` is
    `num-steps128`), so that runs with other trainer settings get other directories; SystemExit for
    an argument that is a cell's setting or that cannot be named."""
    parts, i, cell = {}, 0, cell_flags()
    while i < len(extra):
        flag, _, value = extra[i].partition("=")
        if flag in cell:
            raise SystemExit(f"{flag} after `--` is a setting the sweep sets per run: use {cell[flag]}")
        if not NAMEABLE.fullmatch(flag):
            raise SystemExit(f"cannot name the run for {extra[i]!r} after `--`: pass --flag value pairs")
        if not value and i + 1 < len(extra) and not extra[i + 1].startswith("--"):
            value, i = extra[i + 1], i + 1
        if value and not NAMEABLE_VALUE.fullmatch(value):
            raise SystemExit(f"cannot name the run for {flag} {value!r} after `--`: use letters, digits, .+-")
        if flag in parts:
            raise SystemExit(f"{flag} is given twice after `--`")
        parts[flag] = flag[2:] + value
        i += 1
    return tuple(parts[f] for f in sorted(parts))


@dataclass(frozen=True)
class RunSpec:
    env: str
    method: str  # a slug of variants.METHODS
    seed: int
    sigma_init: float
    total_timesteps: int
    extra: tuple[str, ...] = ()  # trainer arguments after `--`, passed as they are
    # The method's head's own hyperparameters, ((name, value), ...) in its declaration order. Given as a
    # mapping: of some of them, the others at their defaults (other heads' are dropped: they do not apply).
    hyperparameters: tuple[tuple[str, float], ...] = ()

    def __post_init__(self):
        given = dict(self.hyperparameters)
        unknown = set(given) - set(hyperparameters())
        if unknown:
            raise ValueError(f"no head has the hyperparameter(s) {', '.join(sorted(unknown))}")
        own = own_hyperparameters(METHODS[self.method].policy, given)
        object.__setattr__(self, "hyperparameters", tuple(own.items()))

    @property
    def name_pattern(self) -> str:
        """The run ids of this spec's cell, with `{seed}` for the seed: a packed trainer's --exp-name,
        which it formats per seed. Braces of the env id are doubled, so formatting gives them back."""
        variant = variant_name(
            self.method, self.sigma_init, dict(self.hyperparameters), self.total_timesteps, DEFAULT_TIMESTEPS
        )
        variant = "_".join([variant, *passthrough_names(list(self.extra))])
        env = self.env.replace("/", "-").replace("{", "{{").replace("}", "}}")
        return f"{env}__{variant}__s{{seed}}"

    @property
    def run_id(self) -> str:
        return self.name_pattern.format(seed=self.seed)

    @property
    def cell(self) -> RunSpec:
        """What the seeds of one cell share: the spec with seed 0."""
        return replace(self, seed=0)

    def settings(self) -> dict:
        """What the run's summary.json must say for the run to be this spec's (runlog.SETTINGS, and the
        head's own hyperparameters)."""
        m = METHODS[self.method]
        return {
            "env": self.env, "policy": m.policy, "seed": self.seed, "total_timesteps": self.total_timesteps,
            "sigma_init": self.sigma_init, **dict(self.hyperparameters), "ent_coef": m.ent_coef,
        }  # fmt: skip

    def trainer_args(self, logdir: Path, num_seeds: int = 1) -> list[str]:
        """The trainer's arguments for this run, or for seeds seed..seed+num_seeds-1 of its cell in one
        process; with one seed, no --num-seeds and a plain --exp-name, as the trainer had before packs."""
        m = METHODS[self.method]
        packed = ["--num-seeds", str(num_seeds)] if num_seeds > 1 else []
        return [
            "--env", self.env,
            "--policy", m.policy,
            "--seed", str(self.seed), *packed,
            "--total-timesteps", str(self.total_timesteps),
            "--sigma-init", f"{self.sigma_init:g}",
            *[arg for name, value in self.hyperparameters for arg in (flag_of(name), f"{value:g}")],
            "--ent-coef", f"{m.ent_coef:g}",
            "--logdir", str(logdir),
            "--exp-name", self.name_pattern if packed else self.run_id,
            *self.extra,
        ]  # fmt: skip


def expand(
    preset: Preset, envs: list[str], total_timesteps: int, extra: tuple = (), log=note
) -> list[RunSpec]:
    """The grid, in an order that finishes whole seeds of all cells first, so a sweep
    stopped halfway still gives every (task, method) cell some seeds. A head's hyperparameter
    axes (preset.grid) multiply only the heads that declare them; a sigma_init that a head
    cannot take (its max_sigma_init) leaves the head out, with a note."""
    specs, left_out = [], {}
    for seed in preset.seeds:
        for env in envs:
            for method in preset.methods:
                cls = HEADS[METHODS[method].policy]
                own = list(cls.hyperparameters)
                axes = [preset.grid.get(name, [cls.hyperparameters[name].default]) for name in own]
                for sigma in preset.sigma_inits:
                    if sigma >= cls.max_sigma_init:
                        left_out[method, sigma] = cls.max_sigma_init
                        continue
                    for values in itertools.product(*axes):
                        cell = dict(zip(own, values))
                        specs.append(RunSpec(env, method, seed, sigma, total_timesteps, extra, cell))
    for (method, sigma), top in left_out.items():
        log(f"note: leaving out {method} at sigma_init {sigma:g}: its head takes sigma_init < {top:.4g} only")
    return list(dict.fromkeys(specs))  # drop duplicates, keep order


@dataclass(frozen=True)
class Pack:
    """Consecutive seeds of one cell, trained by one trainer process; each seed keeps its own run
    directory, status and Result, so resume and the report stay per seed."""

    specs: tuple[RunSpec, ...]

    @property
    def name(self) -> str:
        """The run id with the seed range for its seed, `..._s1-5`; a one-seed pack's is the run id."""
        first, last = self.specs[0].seed, self.specs[-1].seed
        return self.specs[0].name_pattern.format(seed=first if first == last else f"{first}-{last}")

    def trainer_args(self, logdir: Path) -> list[str]:
        return self.specs[0].trainer_args(logdir, num_seeds=len(self.specs))


def make_packs(specs: list[RunSpec], size: int) -> list[Pack]:
    """The specs as packs of up to `size`: per cell, the maximal runs of consecutive seeds (a packed
    trainer trains a range), cut into chunks of `size` from the lowest seed. Ordered by each pack's
    first spec in `specs`, so expand's order (low seeds of every cell first) carries over."""
    order = {s: i for i, s in enumerate(specs)}
    cells: dict[RunSpec, list[RunSpec]] = {}
    for s in specs:
        cells.setdefault(s.cell, []).append(s)
    packs = []
    for seeds in cells.values():
        chunk: list[RunSpec] = []
        for s in sorted(seeds, key=lambda s: s.seed):
            if chunk and (s.seed != chunk[-1].seed + 1 or len(chunk) == size):
                packs.append(Pack(tuple(chunk)))
                chunk = []
            chunk.append(s)
        packs.append(Pack(tuple(chunk)))
    return sorted(packs, key=lambda p: order[p.specs[0]])


def run_dir(logdir: Path, spec: RunSpec) -> Path:
    """Where the trainer writes a run: --logdir joined with --exp-name."""
    return logdir / spec.run_id


def log_path(logdir: Path, spec: RunSpec | Pack) -> Path:
    """A run's log, or its pack's, which all the pack's seeds share (one process, one output).
    Outside the run directory, so clearing a stale run keeps the log of its failure."""
    return logdir / "logs" / f"{spec.name if isinstance(spec, Pack) else spec.run_id}.log"


def why_incomplete(logdir: Path, spec: RunSpec) -> str | None:
    """None when the spec's run is complete, with this spec's settings; else why not."""
    try:
        return incomplete_reason(read_summary(run_dir(logdir, spec)), spec.settings())
    except BadSummary as e:
        return str(e)


def is_complete(logdir: Path, spec: RunSpec) -> bool:
    return why_incomplete(logdir, spec) is None


@functools.cache
def here_provenance() -> dict:
    """The provenance a run trained now records: the trainer's own function (runlog.provenance), run in
    this Python, which is the trainer's (the default trainer is this interpreter, sys.executable, on this
    checkout's ppo_continuous.py); with envpool's version, which counts only for the runs that recorded it."""
    return provenance("envpool")


@dataclass(frozen=True)
class Resume:
    """What a rerun keeps. `here`: the provenance a kept run's must match (None: no check);
    `accept_provenance` keeps the runs that differ anyway (and still counts them); a diverged run is a
    result, kept, unless `redo_diverged`."""

    here: dict | None = None
    accept_provenance: bool = False
    redo_diverged: bool = False


@dataclass(frozen=True)
class RunState:
    action: str  # keep | redo | new (nothing in the run's place)
    status: str = ""  # of a kept run: complete | diverged
    reason: str = ""  # why a run is redone
    differences: tuple[str, ...] = ()  # of a finished run's provenance from `here`'s
    detail: str = ""  # a kept diverged run's `diverged`


def run_state(logdir: Path, spec: RunSpec, rules: Resume = Resume()) -> RunState:
    """Whether a rerun keeps the spec's run: a complete run, or a diverged one (unless redo_diverged),
    with this spec's settings and, unless accept_provenance, `here`'s provenance; else why not."""
    path = run_dir(logdir, spec)
    if not os.path.lexists(path):
        return RunState("new")
    try:
        summary = read_summary(path)
    except BadSummary as e:
        return RunState("redo", reason=str(e))
    settings = spec.settings()
    if summary.get("status") == "diverged":
        wrong = [k for k, v in settings.items() if not same_setting(summary.get(k), v)]
        if wrong:
            return RunState(
                "redo", reason=f"{wrong[0]} {summary.get(wrong[0])!r}, not {settings[wrong[0]]!r}"
            )
        if rules.redo_diverged:
            return RunState("redo", reason="diverged (--redo-diverged)")
        status = "diverged"
    else:
        why = incomplete_reason(summary, settings)
        if why:
            return RunState("redo", reason=why)
        status = "complete"
    differences = ()
    if rules.here is not None:
        differences = tuple(provenance_differences(summary.get("provenance"), rules.here))
    detail = str(summary.get("diverged", "")) if status == "diverged" else ""
    if differences and not rules.accept_provenance:
        reason = "provenance differs: " + ", ".join(differences)
        return RunState("redo", status, reason, differences)
    return RunState("keep", status, differences=differences, detail=detail)


@dataclass
class Survey:
    """The grid's runs as a rerun finds them: each spec's RunState, in the grid's order."""

    states: dict[RunSpec, RunState]

    def kept(self, status: str) -> list[RunSpec]:
        return [s for s, st in self.states.items() if st.action == "keep" and st.status == status]

    @property
    def todo(self) -> list[RunSpec]:
        return [s for s, st in self.states.items() if st.action != "keep"]

    def provenance_line(self, accepted: bool) -> str | None:
        """`12 complete runs differ in provenance: mujoco 3.1.6 (here 2.3.7): 12; ...`, or None if none do."""
        differ = [st for st in self.states.values() if st.differences]
        if not differ:
            return None
        counts = Counter(d for st in differ for d in st.differences)
        what = "; ".join(f"{d}: {n}" for d, n in counts.most_common())
        kinds = "complete" if all(st.status == "complete" for st in differ) else "complete or diverged"
        tail = (
            "counted as they are (--accept-provenance)"
            if accepted
            else "rerun them, or pass --accept-provenance"
        )
        return f"{len(differ)} {kinds} run{'s' * (len(differ) > 1)} differ in provenance: {what}; {tail}"

    def redo_line(self) -> str | None:
        """Why the runs found in place are redone, counted: `3 runs to redo ...: status 'failed': 2; ...`."""
        reasons = Counter(
            "provenance differs" if st.reason.startswith("provenance") else st.reason
            for st in self.states.values()
            if st.action == "redo"
        )
        if not reasons:
            return None
        n = sum(reasons.values())
        what = "; ".join(f"{r}: {k}" for r, k in reasons.most_common())
        return f"{n} run{'s' * (n > 1)} to redo (the old ones go to {ASIDE_DIR}/, never deleted): {what}"


def survey(logdir: Path, specs: list[RunSpec], rules: Resume = Resume()) -> Survey:
    return Survey({s: run_state(logdir, s, rules) for s in specs})


class RunBusy(Exception):
    """A live trainer holds the run directory (another sweep's, or one a killed sweep left)."""


def set_aside(logdir: Path, spec: RunSpec) -> Path | None:
    """Move whatever is where the spec's run goes (an old run, a stray file) to LOGDIR/aside/, so that
    the rerun starts clean (TensorBoard would mix the old curves in) and nothing is deleted. RunBusy if
    a live trainer holds it: its lock is taken for the move, so no trainer can start writing meanwhile."""
    path = run_dir(logdir, spec)
    if not os.path.lexists(path):
        return None
    try:
        lock = lock_run_dir(path) if path.is_dir() else None
    except BlockingIOError:
        raise RunBusy(f"a live trainer holds {path}: not started (stop that trainer, then rerun)") from None
    try:
        aside = logdir / ASIDE_DIR
        aside.mkdir(exist_ok=True)
        dest = aside / f"{spec.run_id}.{time.strftime('%Y%m%d-%H%M%S')}"
        n = 1
        while os.path.lexists(dest):
            dest, n = aside / f"{spec.run_id}.{time.strftime('%Y%m%d-%H%M%S')}-{n}", n + 1
        path.rename(dest)
        return dest
    finally:
        if lock is not None:
            os.close(lock)


def _die_with_parent(sweep_pid: int) -> None:
    """In the child before exec: get SIGTERM when the thread that started it dies, the sweep killed -9
    included (prctl PR_SET_PDEATHSIG; Linux), and so write an interrupted summary instead of running on.
    The worker thread that starts a trainer waits for it, so it lives as long as the sweep wants the run."""
    _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != sweep_pid:  # the sweep died before prctl: no signal would come
        os.kill(os.getpid(), signal.SIGTERM)


_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


@dataclass
class Result:
    spec: RunSpec
    # done | skipped (complete before) | failed | diverged | interrupted | kept-diverged (diverged before:
    # final unless --redo-diverged) | postponed (not started: --time-limit)
    status: str
    log: Path
    seconds: float = 0.0
    detail: str = ""


def not_started(logdir: Path, pack: Pack) -> list[Result]:
    return [Result(s, "interrupted", log_path(logdir, pack), detail="not started") for s in pack.specs]


class LocalBackend:
    """Runs a pack (one spec, or consecutive seeds of one cell) as a child process on this machine.

    A backend is `run(pack) -> [Result per seed]` (called from worker threads), `interrupt()` (stop
    the runs, each with a grace time to write its summary), `kill()` (stop them now) and
    `close()`; RayBackend is the other one. The grid, the packs and the resume logic are run_all's.
    """

    def __init__(self, trainer: list[str], logdir: Path):
        self.trainer, self.logdir = trainer, logdir
        self.stopping = threading.Event()
        self._procs: dict[int, subprocess.Popen] = {}
        self._deadline = None  # the grace time's end, from the first interrupt()
        self._lock = threading.Lock()

    def run(self, pack: Pack) -> list[Result]:
        if self.stopping.is_set():
            return not_started(self.logdir, pack)
        results, ready, asides = [], [], {}
        # Each seed's directory on its own: a busy or unwritable one fails only its seed.
        for spec in pack.specs:
            t0 = time.time()
            try:
                asides[spec] = set_aside(self.logdir, spec)
                ready.append(spec)
            except RunBusy as e:
                results.append(Result(spec, "failed", log_path(self.logdir, spec), detail=str(e)))
            except OSError as e:  # read-only logdir, full disk: the other seeds and runs go on
                results.append(Result(spec, "failed", log_path(self.logdir, spec), time.time() - t0,
                                      f"{type(e).__name__}: {e}"))  # fmt: skip
        for part in make_packs(ready, len(pack.specs)):  # a failed seed splits the range it was in
            results += self._run_pack(part, asides)
        return results

    def _run_pack(self, pack: Pack, asides: dict) -> list[Result]:
        log = log_path(self.logdir, pack)
        t0 = time.time()
        try:
            rc = self._start_and_wait(pack, log, asides)
        except OSError as e:  # the log could not be written: the pack's seeds fail, others go on
            detail = f"{type(e).__name__}: {e}"
            return [Result(s, "failed", log, time.time() - t0, detail) for s in pack.specs]
        if rc is None:
            return not_started(self.logdir, pack)
        seconds = time.time() - t0
        return [self._result(s, rc, log, seconds, packed=len(pack.specs) > 1) for s in pack.specs]

    def _result(self, spec: RunSpec, rc: int, log: Path, seconds: float, packed: bool) -> Result:
        """The seed's status from its summary and the exit code of its process. A packed process's exit
        code is its seeds' together (0 only if all completed), so there a seed's complete summary is its
        own word; a lone run also needs exit code 0, as before packs."""
        why = why_incomplete(self.logdir, spec)
        if why is None and (rc == 0 or packed):
            return Result(spec, "done", log, seconds)
        try:
            summary = read_summary(run_dir(self.logdir, spec))
        except BadSummary:
            summary = {}
        status = summary.get("status")
        if self.stopping.is_set() or status == "interrupted":  # the sweep's Ctrl-C, or a signal from outside
            return Result(spec, "interrupted", log, seconds, f"exit code {rc} {summary.get('signal', '')}")
        if status == "diverged":
            return Result(spec, "diverged", log, seconds, f"exit code {rc}, {summary.get('diverged')}")
        if rc != 0:
            error = summary.get("error")  # the trainer's, when it got as far as writing a summary
            return Result(spec, "failed", log, seconds, f"exit code {rc}" + (f", {error}" if error else ""))
        return Result(spec, "failed", log, seconds, f"exit code 0 but {why}")

    def _start_and_wait(self, pack: Pack, log: Path, asides: dict) -> int | None:
        """The trainer's exit code, or None if the sweep stopped before it started."""
        cmd = self.trainer + pack.trainer_args(self.logdir)
        # One torch/BLAS thread per trainer: the workers already fill the cores.
        env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a") as f:
            for spec in pack.specs:
                if asides.get(spec):
                    f.write(f"--- the previous {run_dir(self.logdir, spec).name} is kept as {asides[spec]}\n")
            f.write(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd)}\n")
            f.flush()
            with self._lock:  # so that interrupt() sees every process started before it
                if self.stopping.is_set():
                    return None
                # Own session: the terminal's Ctrl-C reaches only the sweep, which then
                # stops each run itself (and whatever the run spawned) in order. The preexec_fn
                # is one prctl call through a function loaded before the fork: no lock, no import,
                # none of what makes preexec_fn unsafe next to threads.
                die_with_sweep = functools.partial(_die_with_parent, os.getpid()) if _LIBC else None
                proc = subprocess.Popen(
                    cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT, start_new_session=True,
                    preexec_fn=die_with_sweep,  # noqa: PLW1509
                )  # fmt: skip
                self._procs[proc.pid] = proc
            rc = proc.wait()
            with self._lock:
                self._procs.pop(proc.pid, None)
        return rc

    def interrupt(self) -> None:
        """SIGINT every running trainer, then SIGKILL the process groups that outlive the grace time."""
        with self._lock:
            self.stopping.set()
            procs = list(self._procs.values())
            # from the first call: an interrupt repeated (a Ray task's) does not restart the grace time
            self._deadline = self._deadline or time.time() + GRACE_SECONDS
        for p in procs:
            _signal_group(p, signal.SIGINT)
        deadline = self._deadline
        for p in procs:
            try:
                p.wait(timeout=max(0.0, deadline - time.time()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)

    def kill(self) -> None:
        with self._lock:
            procs = list(self._procs.values())
        for p in procs:
            _signal_group(p, signal.SIGKILL)

    def close(self) -> None:
        """Leave no trainer behind: after a normal end none runs; after an error in the sweep itself,
        the ones still running are stopped as on Ctrl-C."""
        with self._lock:
            running = [p for p in self._procs.values() if p.poll() is None]
        if running:
            self.interrupt()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)  # the child leads its own group (start_new_session)
    except ProcessLookupError:
        pass


def run_on_node(trainer: list[str], logdir: Path, pack: Pack) -> list[Result]:
    """A Ray task's body: one pack through a LocalBackend on the node that got the task.

    Ray's cancel (the sweep's Ctrl-C) raises KeyboardInterrupt in the task only between
    Python bytecodes, never inside a blocking wait for the trainer, so the run waits in a
    thread while this one polls; the interrupt then stops the trainer as a local sweep does.
    """
    backend = LocalBackend(trainer, logdir)
    if threading.current_thread() is threading.main_thread():
        # Ray's cancel interrupts the worker with SIGINT. A sweep started as a background job inherits
        # SIGINT ignored, and so do the workers of the Ray instance it starts: without Python's handler
        # back, the cancel never arrived and a Ctrl-C waited for the trainers to end by themselves.
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def run():
        # Ray's workers block SIGINT, and a child inherits the signal mask of the thread that
        # starts it: unblocked, the trainer gets the SIGINT that makes it write its summary.
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        return backend.run(pack)

    pool = cf.ThreadPoolExecutor(max_workers=1)
    future = pool.submit(run)
    interrupted = False
    while not future.done():
        # A cancel can come again (RayBackend.interrupt repeats it until the task returns), and may
        # land inside interrupt() itself: the trainers are then stopped again, until none runs.
        try:
            if interrupted:
                backend.interrupt()
            cf.wait([future], timeout=0.5)
        except KeyboardInterrupt:
            interrupted = True
    pool.shutdown(wait=True)
    return future.result()


class RayBackend:
    """Runs each pack as a Ray task of one CPU (a packed trainer is one process with one torch thread),
    on an existing cluster (`address`) or on a local Ray instance of `num_cpus` CPUs that it starts
    (and stops in close()).

    The task runs the pack as LocalBackend does (run_on_node), so logs, run directories and
    results are the same; every node needs this repo and its Python environment at the same
    paths as here, and --logdir on a filesystem that all nodes and this machine share (the
    nodes write the runs, this process reads them to resume and to report).
    """

    def __init__(self, trainer: list[str], logdir: Path, address=None, num_cpus=None):
        try:
            import ray  # only here: the local backend needs no Ray
        except ImportError as e:
            raise SystemExit(f'--backend ray needs ray ({e}): pip install -e ".[ray]"') from e
        self.ray = ray
        if address:
            ray.init(address=address)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False)
        # No retries: a run that fails is reported (and redone by the next sweep), as locally.
        self._task = ray.remote(num_cpus=1, max_retries=0)(run_on_node)
        self.trainer, self.logdir = trainer, logdir
        self.stopping = threading.Event()
        self._refs: set = set()  # tasks submitted and not yet returned
        self._lock = threading.Lock()

    def cpus(self) -> int:
        return int(self.ray.cluster_resources().get("CPU", 1))

    def run(self, pack: Pack) -> list[Result]:
        log = log_path(self.logdir, pack)
        with self._lock:  # so that interrupt() cancels every task submitted before it
            if self.stopping.is_set():
                return not_started(self.logdir, pack)
            ref = self._task.remote(self.trainer, self.logdir, pack)
            self._refs.add(ref)
        t0 = time.time()
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.TaskCancelledError:  # cancelled before a node started it
            return not_started(self.logdir, pack)
        except self.ray.exceptions.RayError as e:  # the task itself failed: a worker or node died
            return after_lost_task(
                self.logdir, pack, log, time.time() - t0, f"ray task failed: {type(e).__name__}"
            )
        finally:
            with self._lock:
                self._refs.discard(ref)

    def interrupt(self) -> None:
        """Cancel every task: a queued one never starts, a running one stops its trainer
        (SIGINT, then SIGKILL after the grace time) and returns its result. The cancel is sent
        again every second while a task has not returned: Ray delivers it as a KeyboardInterrupt
        between the task's bytecodes, and one that arrives before the task waits would be lost
        (a sweep's Ctrl-C then waited for its trainers to end by themselves)."""
        with self._lock:
            self.stopping.set()
            refs = list(self._refs)
        for ref in refs:
            self.ray.cancel(ref)
        threading.Thread(target=self._cancel_again, daemon=True).start()

    def _cancel_again(self) -> None:
        while True:
            time.sleep(1.0)
            with self._lock:
                refs = list(self._refs)
            if not refs:
                return
            for ref in refs:
                self.ray.cancel(ref)

    def kill(self) -> None:
        """Force-cancel every task: Ray kills its worker, and the worker's trainers, which die with
        their parent (PR_SET_PDEATHSIG), get SIGTERM and write their "interrupted" summaries."""
        with self._lock:
            refs = list(self._refs)
        for ref in refs:
            self.ray.cancel(ref, force=True)

    def close(self) -> None:
        self.ray.shutdown()  # stops the instance it started; only disconnects from a cluster


def after_lost_task(logdir: Path, pack: Pack, log: Path, seconds: float, error: str) -> list[Result]:
    """The pack's results when its task failed without returning them (its worker or node died): each
    seed as its summary says, as for a packed process (LocalBackend._result): a seed that completed, or
    diverged, before the loss is that; only the others failed, with `error`."""
    results = []
    for spec in pack.specs:
        try:
            summary = read_summary(run_dir(logdir, spec))
            found = incomplete_reason(summary, spec.settings())
        except BadSummary as e:
            summary, found = {}, str(e)
        if found is None:
            results.append(Result(spec, "done", log, seconds))
        elif summary.get("status") == "diverged":
            results.append(Result(spec, "diverged", log, seconds, f"{error}, {summary.get('diverged')}"))
        else:
            results.append(Result(spec, "failed", log, seconds, f"{error}; the seed's run: {found}"))
    return results


def hms(seconds: float) -> str:
    seconds = round(seconds)
    return f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def eta_seconds(finished: list[Result], left: list[RunSpec], workers: int, in_flight: int | None = None
                ) -> float | None:  # fmt: skip
    """Time until the runs `left` (not yet finished, those in flight included) are done: their steps over
    the sweep's throughput, the steps/s of one run (the done runs' steps over their seconds) times the
    runs in flight: `in_flight` (the seeds of the packs running), by default the workers that still have
    a run (no more than the runs left). A packed run's seconds are its process's, so its steps/s is its
    share of that process's. None until a run of this sweep is done. Runs in flight count whole, so the
    estimate errs long by up to one process's time over the workers."""
    done = [r for r in finished if r.status == "done" and r.seconds > 0]
    if not done:
        return None
    if not left:
        return 0.0
    steps_per_second = sum(r.spec.total_timesteps for r in done) / sum(r.seconds for r in done)
    in_flight = min(workers, len(left)) if in_flight is None else in_flight
    return sum(s.total_timesteps for s in left) / (steps_per_second * in_flight)


def progress_line(r: Result, finished: list[Result], total: int, left: list[RunSpec], workers: int,
                  elapsed: float, in_flight: int | None = None) -> str:  # fmt: skip
    """`[n/N] status: run_id (Xs) | elapsed HH:MM:SS | ETA ~HH:MM:SS` after result r, the last of
    `finished` (this sweep's results so far, skipped runs included)."""
    eta = eta_seconds(finished, left, workers, in_flight)
    detail = f" {r.detail}" if r.detail else ""
    return (f"[{len(finished)}/{total}] {r.status}: {r.spec.run_id} ({r.seconds:.0f}s){detail} "
            f"| elapsed {hms(elapsed)} | ETA {'n/a' if eta is None else '~' + hms(eta)}")  # fmt: skip


def processes_text(n: int) -> str:
    return f"{n} trainer process{'' if n == 1 else 'es'}"


# --------------------------------------------------------------------------- --time-limit

# An env with no complete run yet: a lone seed's step takes GUESS_US_PER_STEP (Humanoid-v4's here, the slowest
# of the paper's tasks), or the slowest env's with records takes longer: a guess had better leave a core idle
# than start a pack that a stop will kill (500 us a seed-step started lone 1M-step seeds ~2 h long).
GUESS_US_PER_STEP = 3500.0
START_SECONDS = 30.0  # a process's start-up and final evaluation, which a summary's seconds leave out
MARGIN = 1.2  # over the median: the heads differ by up to ~1.25x in speed, and this machine is noisy
# A pack of S seeds takes ~(PACK_OVERHEAD_SEEDS + S) units a step: what one process pays once a step for
# all its seeds (the update's per-op cost, mostly) is worth ~2.5 seeds' own cost (bench_pack.py:
# 259 us a step at S = 1, 774 us at S = 8, HalfCheetah-v4).
PACK_OVERHEAD_SEEDS = 2.5


def parse_duration(text: str) -> float:
    """Seconds in `90m`, `2h30m`, `3600s`, `1.5h` or plain seconds (`3600`)."""
    number = r"(\d+(?:\.\d*)?|\.\d+)"
    m = re.fullmatch(rf"{number}|(?:{number}h)?(?:{number}m)?(?:{number}s)?", text.strip())
    if not m or not text.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: write e.g. 90m, 2h30m, 3600s or 3600 (seconds)")
    plain, h, mins, secs = m.groups()
    seconds = float(plain) if plain else 3600 * float(h or 0) + 60 * float(mins or 0) + float(secs or 0)
    if seconds <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: a time limit must be more than 0 s")
    return seconds


class PackTimes:
    """Estimates of a pack's wall time, per env: the median over that env's records of the process's wall
    seconds per step, times the pack's steps, times MARGIN. A record is (pack size n, seconds per step):
    each run of this sweep that is done, from its process's wall time; until this sweep has one for the
    env, each complete run in the logdir, from its summary's training seconds (rollout + update; the
    env's steps are part of the rollout's) over its global_step, plus START_SECONDS, with n its
    `num_seeds` (the sweep's --pack where the summary predates it). A record of n seeds gives a pack of
    m: no less than its time (a smaller pack takes no longer), m/n times it for m > n (one process
    of m seeds takes (PACK_OVERHEAD_SEEDS + m) / (PACK_OVERHEAD_SEEDS + n) times it). Of the logdir's
    records of an env, those made on `cpu` (a summary's provenance cpu; default: cpu_model(), this machine's, where the
    local backend trains) if it has any, else all: machines that step an env several times faster than
    others would have their packs refused on the others' times. No record of the env: the slowest of a
    lone seed at GUESS_US_PER_STEP and every env that has records."""

    def __init__(self, logdir: Path, pack: int, cpu: str | None = None):
        cpu = cpu_model() if cpu is None else cpu
        self._logdir: dict[str, list[tuple[int, float]]] = {}
        on_cpu: dict[str, list[tuple[int, float]]] = {}
        self._sweep: dict[str, list[tuple[int, float]]] = {}
        self._lock = threading.Lock()
        for path in sorted(logdir.glob("*/summary.json")):
            try:
                summary = read_summary(path.parent)
            except BadSummary:
                continue
            seconds, steps = summary.get("seconds"), summary.get("global_step")
            if incomplete_reason(summary) or not isinstance(seconds, dict):
                continue
            try:
                wall = float(seconds["rollout"]) + float(seconds["update"])
            except (KeyError, TypeError, ValueError):
                continue
            n = summary.get("num_seeds", pack)
            if wall > 0 and isinstance(n, int) and n >= 1:
                self._logdir.setdefault(summary["env"], []).append((n, wall / steps))
                if cpu and (summary.get("provenance") or {}).get("cpu") == cpu:
                    on_cpu.setdefault(summary["env"], []).append((n, wall / steps))
        self._logdir.update(on_cpu)

    def learn(self, pack: Pack, results: list[Result]) -> None:
        """A pack of this sweep has ended: its seeds that are done give its wall time."""
        seconds = max([r.seconds for r in results if r.status == "done"], default=0.0)
        if seconds > 0:
            with self._lock:
                steps = pack.specs[0].total_timesteps
                self._sweep.setdefault(pack.specs[0].env, []).append((len(pack.specs), seconds / steps))

    def seconds(self, pack: Pack) -> float:
        env, m, steps = pack.specs[0].env, len(pack.specs), pack.specs[0].total_timesteps
        with self._lock:
            # (records, start-up to add) per env: this sweep's packs, start-up included, over the logdir's
            known = {e: (records, START_SECONDS) for e, records in self._logdir.items()}
            known.update({e: (records, 0.0) for e, records in self._sweep.items()})
        if env in known:
            records, start = known[env]
            return self._per_step(records, m) * steps * MARGIN + start
        guess = [self._per_step([(1, GUESS_US_PER_STEP * 1e-6)], m)]
        per_step = max(guess + [self._per_step(records, m) for records, _ in known.values()])
        return per_step * steps * MARGIN + START_SECONDS

    @staticmethod
    def _per_step(records: list[tuple[int, float]], m: int) -> float:
        """A pack of m seeds' wall seconds per step, from records of n seeds (the median over them)."""
        k = PACK_OVERHEAD_SEEDS
        return statistics.median(s * (k + m) / (k + n) for n, s in records)


def run_all(specs: list[RunSpec], backend, workers: int, log=print, clock=time.monotonic, pack: int = 1,
            rules: Resume = Resume(), time_limit: float | None = None) -> list[Result]:  # fmt: skip
    """The specs whose runs `rules` does not keep (run_state), in packs of up to `pack` seeds (make_packs),
    on `workers` threads that each hand one pack at a time to the backend; a KeyboardInterrupt stops them
    all. With `time_limit` (seconds from now, on `clock`), a pack whose estimate (PackTimes) says it
    cannot end in the time left is not started (a "postponed" result a seed); a running one goes on."""
    start = clock()
    found = survey(backend.logdir, specs, rules)
    results = [Result(s, "skipped", log_path(backend.logdir, s)) for s in found.kept("complete")]
    results += [Result(s, "kept-diverged", log_path(backend.logdir, s), detail=found.states[s].detail)
                for s in found.kept("diverged")]  # fmt: skip
    order = {s: i for i, s in enumerate(specs)}
    results.sort(key=lambda r: order[r.spec])
    todo = found.todo
    packs = make_packs(todo, pack)
    processes = f" ({processes_text(len(packs))} of up to {pack} seeds)" if len(packs) < len(todo) else ""
    diverged = len(found.kept("diverged"))
    kept = f", {diverged} diverged (kept: --redo-diverged reruns)" if diverged else ""
    log(f"{len(specs)} runs: {len(found.kept('complete'))} already complete{kept}, {len(todo)} to run with "
        f"{workers} workers" + processes)  # fmt: skip
    for line in (found.provenance_line(rules.accept_provenance), found.redo_line()):
        if line:
            log(line)
    deadline = None if time_limit is None else start + time_limit
    times = PackTimes(backend.logdir, pack) if deadline is not None else None

    def run_if_it_fits(p: Pack) -> list[Result]:
        later = []
        if deadline is not None:
            # A seed's numbers do not depend on its pack, so a pack that does not fit is cut to the first
            # seeds that do; the others are postponed.
            left_s, whole = deadline - clock(), p
            while len(p.specs) > 1 and times.seconds(p) > left_s:
                p = Pack(p.specs[:-1])
            need = times.seconds(p)
            if need > left_s:
                p = Pack(())
            detail = f"~{hms(times.seconds(whole))} needed, {hms(max(0.0, left_s))} left"
            later = [Result(s, "postponed", log_path(backend.logdir, whole), detail=detail)
                     for s in whole.specs[len(p.specs):]]  # fmt: skip
            if not p.specs:
                return later
        out = backend.run(p)
        if times is not None:
            times.learn(p, out)
        return out + later

    pool = cf.ThreadPoolExecutor(max_workers=workers)
    futures = {pool.submit(run_if_it_fits, p): p for p in packs}
    pending = set(futures)
    left = dict.fromkeys(todo)  # the runs not yet finished, in order
    running = dict.fromkeys(packs)  # the packs not yet finished: the pool runs the first `workers`
    postponed = []  # not logged one by one: a time limit can leave most of a grid
    try:
        while pending:
            # A timeout keeps the main thread able to take KeyboardInterrupt.
            finished, pending = cf.wait(pending, timeout=0.5, return_when=cf.FIRST_COMPLETED)
            for fut in finished:
                running.pop(futures[fut])
                in_flight = sum(len(p.specs) for p in list(running)[:workers])
                pack_results = fut.result()
                for r in pack_results:  # all of them have finished: none is left for the ETA
                    left.pop(r.spec, None)
                for r in pack_results:
                    if r.status == "postponed":
                        if not postponed:
                            log(f"time limit: not starting {futures[fut].name} ({r.detail}), nor any pack "
                                "estimated not to end in time; the packs running finish")  # fmt: skip
                        postponed.append(r)
                        continue
                    results.append(r)
                    elapsed = clock() - start
                    log(progress_line(r, results, len(specs), list(left), workers, elapsed, in_flight))
    except KeyboardInterrupt:
        log("\ninterrupted: stopping running trainers ...")
        # A second Ctrl-C skips the grace time instead of orphaning the runs.
        signal.signal(signal.SIGINT, lambda *_: backend.kill())
        backend.interrupt()
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=True)
        for fut in pending:
            results += not_started(backend.logdir, futures[fut]) if fut.cancelled() else fut.result()
    pool.shutdown(wait=True)
    return results + postponed


def report(results: list[Result], log=print) -> int:
    """The closing summary; the exit code: 130 if a run was interrupted (or not started by a Ctrl-C), 1 if
    one failed or diverged in this sweep, else 0: kept diverged runs are results, and packs a time limit
    left unstarted are for the next sweep."""
    statuses = ("done", "skipped", "failed", "diverged", "interrupted", "kept-diverged", "postponed")
    by = {s: [r for r in results if r.status == s] for s in statuses}
    line = ", ".join(f"{len(by[k])} {k}" for k in statuses[:5])
    if by["kept-diverged"]:
        line += f", {len(by['kept-diverged'])} kept diverged"
    log("\nsummary: " + line)
    for r in by["failed"] + by["diverged"]:
        log(f"  {r.status}: {r.spec.run_id} ({r.detail}); log: {r.log}")
    for r in by["kept-diverged"]:
        log(f"  kept diverged: {r.spec.run_id} ({r.detail}); --redo-diverged reruns it")
    started = [r for r in by["interrupted"] if r.detail != "not started"]
    for r in started:
        log(f"  interrupted: {r.spec.run_id}; log: {r.log}")
    if by["postponed"]:
        packs = len({r.log for r in by["postponed"]})  # a pack's seeds share its log
        runs = len(by["postponed"])
        log(f"time limit: {packs} pack{'s' * (packs > 1)} ({runs} run{'s' * (runs > 1)}) not started; "
            "rerun to continue")  # fmt: skip
    if by["interrupted"]:
        log("rerun the same command to resume: complete runs are skipped")
        return 130
    return 1 if by["failed"] or by["diverged"] else 0


# --------------------------------------------------------------------------- CLI


def parse_list(text: str, cast=str, option: str = "") -> list:
    """Comma-separated values; integers also take ranges, `1-5,8`. SystemExit, naming `option`, for a
    value that is not of its type and for a range that goes down (`5-1`)."""
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if cast is int and "-" in part[1:]:
                cut = part.index("-", 1)  # after a first character that may be a minus
                lo, hi = int(part[:cut]), int(part[cut + 1 :])
                if hi < lo:
                    raise SystemExit(f"{option} {part}: a range goes up, {lo}-{hi} is empty: write {hi}-{lo}")
                out.extend(range(lo, hi + 1))
            else:
                out.append(cast(part))
        except ValueError:
            kind = {int: "an integer (e.g. 1-3 or 1,4,7)", float: "a number (e.g. 0.5,1)"}[cast]
            raise SystemExit(f"{option} {text!r}: {part!r} is not {kind}") from None
    return out


def pack_size(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n} seeds: use 1 or more (1: one trainer process per run)")
    return n


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="run_sweep.sh",
        description="Run a preset grid of ppo_continuous.py trainings, resumably. "
        "Arguments after `--` are passed to every trainer call. Exit code: 130 if a run was interrupted, "
        "1 if one failed or diverged in this sweep, else 0 (also when --time-limit left packs unstarted).",
    )
    p.add_argument("preset", choices=sorted(PRESETS))
    p.add_argument(
        "-j",
        "--jobs",
        type=int,
        help="parallel trainer processes (default: the cores here; with --backend ray, the cluster's CPUs; "
        "the local Ray instance that --backend ray starts without --address gets -j CPUs)",
    )
    p.add_argument("--envs", help="comma-separated env ids instead of the preset's")
    p.add_argument(
        "--methods",
        help="comma-separated methods instead of the preset's (a method: a head, the trainer's --policy, "
        f"plus settings, as gentmax is gaussian with ent_coef 0.01); from {', '.join(METHODS)}",
    )
    p.add_argument("--policies", help="the former name of --methods (deprecated: a method is not a --policy)")
    p.add_argument("--seeds", help="seeds instead of the preset's, e.g. 1-3 or 1,4,7")
    p.add_argument("--sigma-inits", help="comma-separated sigma_init values instead of the preset's")
    for name in hyperparameters():  # the heads' own (policies.Hyperparameter), e.g. --ks, --d-mins
        heads = ", ".join(n for n, cls in HEADS.items() if name in cls.hyperparameters)
        p.add_argument(grid_option(name), dest=f"grid_{name}", metavar=f"{name.upper()}S",
                       help=f"comma-separated {name} values ({heads}) instead of the preset's")  # fmt: skip
    p.add_argument("--total-timesteps", type=int, default=DEFAULT_TIMESTEPS)
    p.add_argument(
        "--logdir", type=Path, default=ROOT / "runs", help="default: runs/ in the repo, shared by all presets"
    )
    p.add_argument(
        "--pack",
        type=pack_size,
        default=DEFAULT_PACK,
        metavar="N",
        help=f"train up to N consecutive seeds of a cell in one trainer process (default {DEFAULT_PACK}); "
        "1: one process per run",
    )
    p.add_argument("--dry-run", action="store_true",
                   help="print the trainer commands, count runs and processes; run nothing")  # fmt: skip
    p.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: child processes here (default); ray: one Ray task of one CPU per trainer process",
    )
    p.add_argument(
        "--address",
        help="with --backend ray: the cluster to submit to (as for ray.init, e.g. HEAD:6379); "
        "without it, a local Ray instance is started for the sweep",
    )
    p.add_argument(
        "--trainer",
        default=os.environ.get(TRAINER_ENV_VAR),
        help=f"trainer command (default: ${TRAINER_ENV_VAR} or this Python on ppo_continuous.py; runs' "
        "provenance is checked against this Python's packages either way)",
    )
    p.add_argument(
        "--accept-provenance",
        action="store_true",
        help="count a complete (or diverged) run as it is even if its provenance (Python, torch, numpy, "
        "scipy, gymnasium or mujoco version, a dirty tree; not the commit) differs from this environment's",
    )
    p.add_argument(
        "--redo-diverged",
        action="store_true",
        help="rerun the runs that diverged (by default a divergence is a result: kept, skipped)",
    )
    p.add_argument(
        "--time-limit",
        type=parse_duration,
        metavar="DURATION",
        help="start no pack that is estimated not to end within DURATION of the sweep's start (90m, "
        "2h30m, 3600s, 3600); the packs running finish. Estimate: the median wall seconds per step of "
        "the env's runs done in this sweep, else of its complete runs in the logdir (their summaries' "
        f"seconds, +{START_SECONDS:g} s start-up), x{MARGIN:g}, scaled to the pack's seeds; with neither, "
        f"the slowest of the envs that have either and of a lone seed at {GUESS_US_PER_STEP:g} us a step",
    )
    return p


def refuse_sweep_options(extra: list[str], parser: argparse.ArgumentParser) -> None:
    """SystemExit for an option of the sweep's own after `--` (`-- --dry-run`), where it would go to every
    trainer instead (and into the run names), and not do what it says."""
    short = {o for o in parser._option_string_actions if not o.startswith("--")}
    for arg in extra:
        flag = arg.partition("=")[0]
        if flag in parser._option_string_actions or (not arg.startswith("--") and arg[:2] in short):
            raise SystemExit(
                f"{arg} after `--` is an option of the sweep, not of the trainer: put it before `--` "
                "(what comes after `--` goes to every trainer call)"
            )


def specs_from_args(args: argparse.Namespace, extra: list[str] = (), log=note) -> list[RunSpec]:
    preset = PRESETS[args.preset]
    if args.policies and not args.methods:
        log("note: --policies is now --methods (a method: a head, the trainer's --policy, plus settings)")
        args.methods = args.policies
    if args.methods:
        methods = parse_list(args.methods)
        unknown = [m for m in methods if m not in METHODS]
        if unknown:
            raise SystemExit(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
        preset = replace(preset, methods=methods)
    if args.seeds:
        preset = replace(preset, seeds=parse_list(args.seeds, int, "--seeds"))
    if args.sigma_inits:
        preset = replace(preset, sigma_inits=parse_list(args.sigma_inits, float, "--sigma-inits"))
    for name in hyperparameters():
        text = getattr(args, f"grid_{name}", None)
        if text:
            preset = replace(preset, grid={**preset.grid, name: parse_list(text, float, grid_option(name))})
    passthrough_names(list(extra))  # refuses what it cannot name, before any run starts
    envs = parse_list(args.envs) if args.envs else preset.tasks(log)
    return expand(preset, envs, args.total_timesteps, tuple(extra), log)


def _raise_interrupt(signum, frame):
    # SIGTERM (e.g. from a job scheduler) stops the sweep the way Ctrl-C does.
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1 :]
    parser = build_parser()
    refuse_sweep_options(extra, parser)
    args = parser.parse_args(argv)
    specs = specs_from_args(args, extra)
    logdir = args.logdir.resolve()
    # This interpreter: the trainer runs in the sweep's environment, whose provenance here_provenance() is.
    trainer = shlex.split(args.trainer) if args.trainer else [sys.executable, str(ROOT / "ppo_continuous.py")]
    rules = Resume(here_provenance(), args.accept_provenance, args.redo_diverged)
    if rules.here["dirty"]:
        note("warning: tracked files of this checkout have uncommitted changes: its runs record a dirty "
             "tree, which a later sweep counts complete only with --accept-provenance")  # fmt: skip
    if args.dry_run:
        # Each kept run (as a process of its own would run it) and each pack, at the place of its first
        # run in the grid: with --pack 1, the listing of the sweep before packs.
        found = survey(logdir, specs, rules)
        kept = {s: st.status for s, st in found.states.items() if st.action == "keep"}
        packs = make_packs(found.todo, args.pack)
        order = {s: i for i, s in enumerate(specs)}
        for p in sorted([Pack((s,)) for s in kept] + packs, key=lambda p: order[p.specs[0]]):
            status = kept.get(p.specs[0])
            print((f"[{status}] " if status else "") + shlex.join(trainer + p.trainer_args(logdir)))
        for line in (found.provenance_line(args.accept_provenance), found.redo_line()):
            if line:
                print(line)
        diverged = len(found.kept("diverged"))
        complete = f"{len(found.kept('complete'))} complete" + (f", {diverged} diverged" if diverged else "")
        todo = len(found.todo)
        print(f"{len(specs)} runs ({complete}, {todo} to run in {processes_text(len(packs))})")
        return 0
    if args.address and args.backend != "ray":
        raise SystemExit("--address is for --backend ray")
    if args.backend == "ray":
        backend = RayBackend(trainer, logdir, args.address, num_cpus=args.jobs or default_workers())
        jobs = args.jobs or backend.cpus()
    else:
        backend, jobs = LocalBackend(trainer, logdir), args.jobs or default_workers()
    # After ray.init, which installs handlers of its own. Also for SIGINT: a sweep started
    # with `&` from a script inherits SIGINT ignored, and so would its trainers, which then
    # could not write their "interrupted" summaries.
    signal.signal(signal.SIGINT, _raise_interrupt)
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        results = run_all(
            specs, backend, max(1, jobs), pack=args.pack, rules=rules, time_limit=args.time_limit
        )
    finally:
        backend.close()
    return report(results)


if __name__ == "__main__":
    # Run as the importable module `tgppo.sweep`, not as __main__, so that Ray sends a node the
    # runs and their task by reference to this module, which the node imports.
    from tgppo import sweep  # noqa: PLW0406

    sys.exit(sweep.main())
