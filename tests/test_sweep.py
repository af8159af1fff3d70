"""run_sweep.sh / sweep.py: preset sizes, overrides, resume, failures, Ctrl-C, one real
toy-task run through the trainer (the same on a local Ray instance: tests/test_sweep_ray.py)."""

from __future__ import annotations

import collections
import dataclasses
import errno
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from policies import head_hyperparameters
from tgppo import runlog, sweep

ROOT = Path(__file__).resolve().parents[1]
FAKE = f"{sys.executable} {ROOT / 'tests' / 'fake_trainer.py'}"
# The sweep as README runs it (run_sweep.sh, which execs `python -m tgppo.sweep`), on this Python.
SWEEP = ["env", f"PYTHON={sys.executable}", "bash", str(ROOT / "run_sweep.sh")]


def dry_run_count(capsys, *args) -> int:
    assert sweep.main([*args, "--dry-run"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    return int(last.split()[0])


@pytest.mark.parametrize(
    "preset, runs",
    [
        ("table1", 8 * 6 * 10),  # 480: 8 MuJoCo tasks x 6 heads x 10 seeds
        ("table1-sigma1", 8 * 5 * 10),  # no Beta
        ("bias", 8 * 3 * 10),
        ("ablation-dmin", 8 * 5 * 10),
        ("ablation-k", 8 * 4 * 10),
    ],
)
def test_preset_dry_run_counts(capsys, preset, runs):
    assert dry_run_count(capsys, preset) == runs


def test_highdim_counts_humanoidbench_only_where_installed(capsys, monkeypatch):
    monkeypatch.setattr(sweep, "installed", lambda module: True)
    assert dry_run_count(capsys, "highdim") == 4 * 3 * 5
    monkeypatch.setattr(sweep, "installed", lambda module: module != "humanoid_bench")
    assert dry_run_count(capsys, "highdim") == 2 * 3 * 5
    notes = []
    assert "h1hand-walk-v0" not in sweep.highdim_tasks(notes.append)
    assert any("humanoid_bench is not installed" in n for n in notes)


@pytest.mark.parametrize("pack, processes", [([], 96), (["--pack", "1"], 480)])  # default: 5 seeds a process
def test_run_sweep_sh_table1_is_480_runs(tmp_path, pack, processes):
    out = subprocess.run(
        ["bash", str(ROOT / "run_sweep.sh"), "table1", "--dry-run", "--logdir", str(tmp_path), *pack],
        env=dict(os.environ, PYTHON=sys.executable),
        capture_output=True,
        text=True,
        check=True,
    )
    lines = out.stdout.strip().splitlines()
    assert lines[-1] == f"480 runs (0 complete, 480 to run in {processes} trainer processes)"
    assert len(lines) == processes + 1
    assert "Pusher-v" in out.stderr  # says which Pusher and why


@pytest.mark.parametrize("mujoco_version, pusher", [("2.3.7", "Pusher-v4"), ("3.1.6", "Pusher-v5")])
def test_pusher_version_follows_mujoco(monkeypatch, mujoco_version, pusher):
    monkeypatch.setattr(sweep.importlib.metadata, "version", lambda name: mujoco_version)
    notes = []
    assert sweep.pusher_id(notes.append) == pusher
    assert mujoco_version in notes[0]


def test_overrides_and_run_names(capsys, tmp_path):
    args = f"ablation-dmin --envs Hopper-v4,Swimmer-v4 --seeds 1-3 --total-timesteps 4096 --logdir {tmp_path}"
    args = args.split()
    assert dry_run_count(capsys, *args) == 2 * 5 * 3
    specs = sweep.specs_from_args(sweep.build_parser().parse_args(args), log=lambda *_: None)
    names = {s.run_id for s in specs}
    assert "Hopper-v4__sa-tgaussian_dmin0.1_T4096__s2" in names
    assert "Swimmer-v4__sa-tgaussian_T4096__s3" in names  # d_min 0.01 is the default: not in the name

    def specs(*argv):
        return sweep.specs_from_args(sweep.build_parser().parse_args(list(argv)), log=lambda *_: None)

    # GEntmax is the gaussian head with ent_coef 0.01; k and d_min don't multiply it.
    bias = specs("bias", "--methods", "gentmax", "--seeds", "1")
    # --policies, the former name of --methods, still works (README's and running campaigns' commands)
    assert specs("bias", "--policies", "gentmax", "--seeds", "1") == bias
    assert len(bias) == 8
    cmd = bias[0].trainer_args(tmp_path)
    assert cmd[cmd.index("--policy") + 1] == "gaussian" and cmd[cmd.index("--ent-coef") + 1] == "0.01"


def test_shared_runs_have_one_name_across_presets():
    # ablation-k's k = 2 and ablation-dmin's d_min = 0.01 are table1's SA-TGaussian runs.
    ids = {
        p: {s.run_id for s in sweep.expand(sweep.PRESETS[p], ["Hopper-v4"], sweep.DEFAULT_TIMESTEPS)}
        for p in ("table1", "ablation-k", "ablation-dmin")
    }
    assert "Hopper-v4__sa-tgaussian__s1" in ids["table1"] & ids["ablation-k"] & ids["ablation-dmin"]


def _sweep(logdir, *extra, env=None, pack=1, **kw):
    """2 methods x seeds 1-2 with the fake trainer; a process per run unless `pack` says otherwise, so that
    the tests written before packs check that --pack 1 is the sweep they were written for."""
    args = "table1 --envs ToyTarget-v0 --methods gaussian,tgaussian --seeds 1-2 --total-timesteps 256 -j 2"
    cmd = [*SWEEP, *args.split(), "--logdir", str(logdir)]
    cmd += ["--pack", str(pack), *extra]
    env = dict(os.environ, TGPPO_TRAINER=FAKE, **(env or {}))
    return subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, **kw)


def _status(logdir, run_id):
    return json.loads((Path(logdir) / run_id / "summary.json").read_text())["status"]


def test_resume_skips_complete_reruns_failed_and_interrupted(tmp_path):
    # First pass: seed 2 fails; the other runs finish, and the failure is reported with its log.
    first = _sweep(tmp_path, env={"FAKE_FAIL_SEEDS": "2"})
    assert first.returncode == 1, first.stdout + first.stderr
    assert "2 done, 0 skipped, 2 failed" in first.stdout
    failed_log = tmp_path / "logs" / "ToyTarget-v0__gaussian_T256__s2.log"
    assert f"(exit code 1, RuntimeError: fake failure); log: {failed_log}" in first.stdout
    assert "fake failure" in failed_log.read_text()
    assert "OMP_NUM_THREADS = 1" in failed_log.read_text()
    # A run left interrupted (e.g. by a power cut) is redone too.
    (tmp_path / "ToyTarget-v0__tgaussian_T256__s1" / "summary.json").write_text(
        json.dumps({"status": "interrupted", "total_timesteps": 256})
    )
    second = _sweep(tmp_path)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "3 done, 1 skipped, 0 failed" in second.stdout
    for seed in (1, 2):
        for m in ("gaussian", "tgaussian"):
            assert _status(tmp_path, f"ToyTarget-v0__{m}_T256__s{seed}") == "complete"
    assert failed_log.read_text().count("=== ") == 2  # the log keeps both attempts
    # The runs that were redone are kept aside, not deleted.
    aside = sorted(p.name.split(".")[0] for p in (tmp_path / "aside").iterdir())
    assert aside == ["ToyTarget-v0__gaussian_T256__s2", "ToyTarget-v0__tgaussian_T256__s1",
                     "ToyTarget-v0__tgaussian_T256__s2"]  # fmt: skip
    third = _sweep(tmp_path)
    assert "0 done, 4 skipped" in third.stdout


def _slow_sweep(logdir, pack=1, **popen):
    """A sweep of 3 runs on 2 workers whose fake trainers sleep 60 s, returned with the trainers' pids
    once both workers' trainers are up (with --pack 2: seeds 1-2 in one, seed 3 in the other)."""
    args = "table1 --envs ToyTarget-v0 --methods gaussian --seeds 1-3 --total-timesteps 256 -j 2"
    proc = subprocess.Popen(
        [*SWEEP, *args.split(), "--logdir", str(logdir), "--pack", str(pack)],
        env=dict(os.environ, TGPPO_TRAINER=FAKE, FAKE_SLEEP="60"),
        **popen,
    )
    logs = Path(logdir) / "logs"
    deadline = time.time() + 30
    while time.time() < deadline:
        started = [p.read_text() for p in logs.glob("*.log")] if logs.exists() else []
        pids = [int(t.split(" pid ")[1].split()[0]) for t in started if "fake trainer" in t]
        if len(pids) == 2:
            return proc, pids
        time.sleep(0.1)
    proc.kill()
    pytest.fail("the fake trainers never started")


@pytest.mark.parametrize("pack", [1, 2])
def test_ctrl_c_stops_runs_and_they_resume(tmp_path, pack):
    proc, _ = _slow_sweep(tmp_path, pack, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t0 = time.time()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=30)
    assert time.time() - t0 < 10  # not the 60 s sleep
    assert proc.returncode == 130, out
    assert "0 done, 0 skipped, 0 failed, 0 diverged, 3 interrupted" in out
    # The trainers got SIGINT and wrote their interrupted summaries: a process per run, so the third never
    # started; or seeds 1-2 in one process, each with its summary, and seed 3 in the other.
    started = (1, 2) if pack == 1 else (1, 2, 3)
    statuses = [_status(tmp_path, f"ToyTarget-v0__gaussian_T256__s{s}") for s in started]
    assert statuses == ["interrupted"] * len(started)
    assert (tmp_path / "ToyTarget-v0__gaussian_T256__s3").exists() == (pack == 2)
    again = _sweep(tmp_path, "--methods", "gaussian", "--seeds", "1-3", pack=pack)
    assert "3 done, 0 skipped" in again.stdout


def test_a_diverged_run_is_kept_a_sigterm_killed_one_redone(tmp_path):
    first = _sweep(tmp_path, env={"FAKE_DIVERGE_SEEDS": "1", "FAKE_SIGTERM_SEEDS": "2"})
    assert first.returncode == 130, first.stdout + first.stderr  # interrupted runs: rerun to resume
    assert "0 done, 0 skipped, 0 failed, 2 diverged, 2 interrupted" in first.stdout
    assert "diverged: ToyTarget-v0__gaussian_T256__s1 (exit code 1, {'quantity': 'parameters'" in first.stdout
    assert "interrupted: ToyTarget-v0__tgaussian_T256__s2; log:" in first.stdout
    assert _status(tmp_path, "ToyTarget-v0__gaussian_T256__s1") == "diverged"
    s2 = json.loads((tmp_path / "ToyTarget-v0__gaussian_T256__s2" / "summary.json").read_text())
    assert s2["status"] == "interrupted" and s2["signal"] == "SIGTERM"
    # A divergence is a result (Table 1's "k of n diverged"): kept where it is, reported, not redone.
    again = _sweep(tmp_path)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "4 runs: 0 already complete, 2 diverged (kept: --redo-diverged reruns), 2 to run" in again.stdout
    assert (
        "2 runs to redo (the old ones go to aside/, never deleted): status 'interrupted': 2" in again.stdout
    )
    assert "summary: 2 done, 0 skipped, 0 failed, 0 diverged, 0 interrupted, 2 kept diverged" in again.stdout
    assert "kept diverged: ToyTarget-v0__gaussian_T256__s1 ({'quantity': 'parameters', 'update': 3" \
        in again.stdout  # fmt: skip
    assert _status(tmp_path, "ToyTarget-v0__gaussian_T256__s1") == "diverged"
    # --redo-diverged reruns them, the diverged runs kept aside.
    redo = _sweep(tmp_path, "--redo-diverged")
    assert redo.returncode == 0 and "2 done, 2 skipped, 0 failed" in redo.stdout, redo.stdout + redo.stderr
    assert "2 runs to redo (the old ones go to aside/, never deleted): diverged (--redo-diverged): 2" \
        in redo.stdout  # fmt: skip
    kept = [json.loads((p / "summary.json").read_text()) for p in (tmp_path / "aside").iterdir()]
    assert sorted((k["seed"], k["status"]) for k in kept) == [(1, "diverged")] * 2 + [(2, "interrupted")] * 2
    assert "0 done, 4 skipped" in _sweep(tmp_path).stdout


SPEC = sweep.RunSpec("ToyTarget-v0", "gaussian", 1, 0.5, 256)
# A summary as the trainer writes it: every head's hyperparameters among its settings (the cell's: its head's)
GOOD = {**head_hyperparameters({}), **SPEC.settings(), "status": "complete", "global_step": 256,
        "final_return": -3.0, "final_abar": 0.1, "final_action_std": 0.4}  # fmt: skip


@pytest.mark.parametrize(
    "summary, reason",
    [
        (GOOD, None),
        ({**GOOD, "final_return": None}, None),  # no episode ended in the last 10% of the steps: complete
        ({"status": "complete", "total_timesteps": 256}, "lacks (or mistypes) env, policy, seed"),
        ([1, 2], "holds a list, not an object"),
        ("{not json", "unreadable summary.json"),
        ({k: v for k, v in GOOD.items() if k != "final_return"}, "no final_return"),
        ({**GOOD, "sigma_init": 0.3}, "sigma_init 0.3, not 0.5"),  # two settings in one cell
        ({**GOOD, "ent_coef": 0.01}, "ent_coef 0.01, not 0.0"),
        ({**GOOD, "status": "diverged"}, "status 'diverged'"),
        ({**GOOD, "seed": True}, "mistypes) seed"),
    ],
)
def test_complete_means_status_fields_and_the_cell_s_settings(tmp_path, summary, reason):
    (tmp_path / SPEC.run_id).mkdir()
    text = summary if isinstance(summary, str) else json.dumps(summary)
    (tmp_path / SPEC.run_id / "summary.json").write_text(text)
    got = sweep.why_incomplete(tmp_path, SPEC)
    assert got == reason if reason is None else reason in got


def test_a_cell_s_hyperparameters_are_its_head_s(tmp_path):
    """A run counts for its cell when its head's own hyperparameters are the cell's; other heads' do not apply
    (a gaussian run is one whatever its k), and the cell's values are its name's."""
    sa = sweep.RunSpec("ToyTarget-v0", "sa-tgaussian", 1, 0.5, 256, hyperparameters={"d_min": 0.1})
    assert (sa.settings()["k"], sa.settings()["d_min"]) == (2.0, 0.1) and "k" not in SPEC.settings()
    assert sa.run_id == "ToyTarget-v0__sa-tgaussian_dmin0.1_T256__s1"
    assert "--d-min 0.1" in " ".join(sa.trainer_args(tmp_path)) and "--k" not in SPEC.trainer_args(tmp_path)
    for spec, summary, reason in [
        (sa, {**GOOD, **sa.settings(), "d_min": 0.01}, "d_min 0.01, not 0.1"),
        (sa, {**GOOD, **sa.settings()}, None),
        (SPEC, {**GOOD, "k": 3.0}, None),
    ]:
        (tmp_path / spec.run_id).mkdir(exist_ok=True)
        (tmp_path / spec.run_id / "summary.json").write_text(json.dumps(summary))
        got = sweep.why_incomplete(tmp_path, spec)
        assert got == reason if reason is None else reason in got


def test_corrupt_or_foreign_summaries_are_rerun_and_kept_aside(tmp_path):
    foreign = json.dumps({**GOOD, "sigma_init": 0.3})  # another setting filed under the default's name
    bad = ['{"status": "complete", "total_timesteps": 256}', "[1, 2]", foreign]
    names = [f"ToyTarget-v0__{m}_T256__s{s}" for m, s in [("gaussian", 1), ("gaussian", 2), ("tgaussian", 1)]]
    for name, text in zip(names, bad):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(text)
    (tmp_path / "ToyTarget-v0__tgaussian_T256__s2").write_text("a file where a run directory goes")
    out = _sweep(tmp_path)
    assert out.returncode == 0 and "4 done, 0 skipped, 0 failed" in out.stdout, out.stdout + out.stderr
    kept = {p.name.split(".")[0]: p for p in (tmp_path / "aside").iterdir()}
    assert sorted(kept) == sorted([*names, "ToyTarget-v0__tgaussian_T256__s2"])
    assert (kept[names[1]] / "summary.json").read_text() == "[1, 2]"


# --------------------------------------------------------------------------- provenance


HERE = {**sweep.here_provenance(), "dirty": False}  # as a run from a clean tree records it
HERE_MUJOCO = HERE["packages"]["mujoco"]
# A tree with changes (a developer's, before a commit) makes real trainers record a dirty tree, which a
# resume keeps only with --accept-provenance: the tests that resume real runs pass it there.
ACCEPT_IF_DIRTY = ["--accept-provenance"] if sweep.here_provenance()["dirty"] else []


def test_the_sweep_finds_the_provenance_the_trainer_records(capsys, monkeypatch, tmp_path):
    """The trainer's own function (runlog.provenance), in the trainer's Python: the sweep's by default."""
    assert sweep.here_provenance() == runlog.provenance("envpool")
    assert set(runlog.PROVENANCE_PACKAGES) <= set(sweep.here_provenance()["packages"])  # it records them
    monkeypatch.delenv(sweep.TRAINER_ENV_VAR, raising=False)
    dry = ["table1", "--envs", "ToyTarget-v0", "--seeds", "1", "--logdir", str(tmp_path), "--dry-run"]
    assert sweep.main(dry) == 0
    cmd = capsys.readouterr().out.splitlines()[0].split()
    assert cmd[:2] == [sys.executable, str(ROOT / "ppo_continuous.py")]


@pytest.mark.parametrize(
    "recorded, differences",
    [
        (HERE, []),
        ({**HERE, "commit": "0" * 40, "cpu": "AMD EPYC", "blas": "openblas"}, []),  # none of these counts
        ({**HERE, "packages": {**HERE["packages"], "mujoco": "3.1.6"}},
         [f"mujoco 3.1.6 (here {HERE_MUJOCO})"]),
        ({**HERE, "python": "3.9.0"}, [f"python 3.9.0 (here {HERE['python']})"]),
        ({**HERE, "dirty": True}, ["dirty tree"]),
        ({**HERE, "dirty": None}, []),  # an installed copy, no git: unknown, as the trainer has it
        (None, ["no provenance recorded"]),
        ({**HERE, "packages": {k: v for k, v in HERE["packages"].items() if k != "torch"}},
         [f"torch not recorded (here {HERE['packages']['torch']})"]),
        # envpool only where the run recorded it (its backend)
        ({**HERE, "packages": {**HERE["packages"], "envpool": "0.0.1"}},
         [f"envpool 0.0.1 (here {HERE['packages']['envpool'] or 'not installed'})"]),
        ({**HERE, "packages": {k: v for k, v in HERE["packages"].items() if k != "envpool"}}, []),
    ],
)  # fmt: skip
def test_provenance_differences(recorded, differences):
    assert runlog.provenance_differences(recorded, HERE) == differences


def test_the_cpu_is_told_apart_by_its_microarchitecture_not_only_its_model_name():
    """A virtual machine names two generations of EPYC alike, whose kernels round otherwise."""
    block = "processor\t: {n}\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: {model}\n" \
        "model name\t: AMD EPYC\nstepping\t: 2\nflags\t\t: fpu sse4_2 avx {isa} fma\n\n"  # fmt: skip
    zen = block.format(n=0, model=1, isa="avx2") + block.format(n=1, model=1, isa="avx2")
    assert runlog.cpu_model(zen) == "AMD EPYC (family 23 model 1 stepping 2, avx2)"
    assert runlog.cpu_model(block.format(n=0, model=49, isa="avx512f avx2")) != runlog.cpu_model(zen)
    assert runlog.cpu_model("processor\t: 0\nmodel name\t: Apple M2\n") == "Apple M2"
    assert runlog.provenance("gym")["cpu"] == runlog.cpu_model()


def _rewrite_summary(logdir, run_id, **changes):
    path = Path(logdir) / run_id / "summary.json"
    summary = json.loads(path.read_text())
    for key, value in changes.items():
        if value is None:
            summary.pop(key, None)
        else:
            summary[key] = value
    path.write_text(json.dumps(summary))


def test_a_run_of_another_environment_is_not_complete_without_accept_provenance(tmp_path, capsys):
    first = _sweep(tmp_path)
    assert first.returncode == 0 and "4 done" in first.stdout, first.stdout + first.stderr
    runs = {(m, s): f"ToyTarget-v0__{m}_T256__s{s}" for m in ("gaussian", "tgaussian") for s in (1, 2)}
    _rewrite_summary(tmp_path, runs["gaussian", 1], provenance={**HERE, "packages": {**HERE["packages"],
                     "mujoco": "3.1.6"}})  # fmt: skip
    _rewrite_summary(tmp_path, runs["gaussian", 2], provenance=None)  # a run older than the field
    _rewrite_summary(tmp_path, runs["tgaussian", 1], provenance={**HERE, "dirty": True})
    _rewrite_summary(tmp_path, runs["tgaussian", 2], provenance={**HERE, "commit": "0" * 40, "cpu": "x"})
    dry = ["table1", "--envs", "ToyTarget-v0", "--methods", "gaussian,tgaussian", "--seeds", "1-2",
           "--total-timesteps", "256", "--pack", "1", "--logdir", str(tmp_path), "--trainer", FAKE,
           "--dry-run"]  # fmt: skip
    differ = (f"3 complete runs differ in provenance: mujoco 3.1.6 (here {HERE_MUJOCO}): 1; dirty tree: 1; "
              "no provenance recorded: 1")  # in the grid's order: seed 1 of both methods first  # fmt: skip
    assert sweep.main(dry) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-3:] == [
        f"{differ}; rerun them, or pass --accept-provenance",
        "3 runs to redo (the old ones go to aside/, never deleted): provenance differs: 3",
        "4 runs (1 complete, 3 to run in 3 trainer processes)",
    ]
    assert [line.startswith("[complete] ") for line in lines[:4]] == [False, False, False, True]
    assert sweep.main([*dry, "--accept-provenance"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-2:] == [f"{differ}; counted as they are (--accept-provenance)",
                          "4 runs (4 complete, 0 to run in 0 trainer processes)"]  # fmt: skip
    assert "0 done, 4 skipped" in _sweep(tmp_path, "--accept-provenance").stdout
    # Without it, they are rerun, saying why, and the old ones are kept aside.
    second = _sweep(tmp_path)
    assert second.returncode == 0, second.stdout + second.stderr
    assert f"{differ}; rerun them, or pass --accept-provenance" in second.stdout
    assert "3 done, 1 skipped, 0 failed" in second.stdout
    kept = sorted(p.name.split(".")[0] for p in (tmp_path / "aside").iterdir())
    assert kept == sorted(runs[k] for k in [("gaussian", 1), ("gaussian", 2), ("tgaussian", 1)])
    assert "0 done, 4 skipped" in _sweep(tmp_path).stdout
    # A diverged run is kept only with this environment's provenance, too.
    _rewrite_summary(tmp_path, runs["gaussian", 1], status="diverged", provenance={**HERE, "dirty": True})
    spec = sweep.RunSpec("ToyTarget-v0", "gaussian", 1, 0.5, 256)
    rules = sweep.Resume(HERE)
    assert sweep.run_state(tmp_path, spec, rules).reason == "provenance differs: dirty tree"
    assert (
        sweep.run_state(tmp_path, spec, dataclasses.replace(rules, accept_provenance=True)).status
        == "diverged"
    )


def test_an_unwritable_logdir_fails_each_run_and_still_reports(tmp_path):
    """Read-only simulated by a logdir below a file (as root, a chmod'ed directory stays writable):
    every filesystem step fails as on a read-only mount, with an OSError."""
    (tmp_path / "file").write_text("")
    out = _sweep(tmp_path / "file" / "runs")
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    assert "summary: 0 done, 0 skipped, 4 failed" in out.stdout
    assert "failed: ToyTarget-v0__gaussian_T256__s1 (NotADirectoryError:" in out.stdout


def test_one_failing_filesystem_step_fails_only_its_run(tmp_path, monkeypatch):
    def read_only(logdir, spec):
        if spec.seed == 1:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(logdir / spec.run_id))

    monkeypatch.setattr(sweep, "set_aside", read_only)
    specs = [dataclasses.replace(SPEC, seed=s) for s in (1, 2)]
    results = sweep.run_all(specs, sweep.LocalBackend(FAKE.split(), tmp_path), 2, log=lambda *_: None)
    assert sorted((r.spec.seed, r.status) for r in results) == [(1, "failed"), (2, "done")]
    assert "Read-only file system" in next(r.detail for r in results if r.status == "failed")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"  # a zombie has ended
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("pack", [1, 2])
def test_trainers_do_not_outlive_a_sweep_killed_with_9(tmp_path, pack):
    proc, pids = _slow_sweep(tmp_path, pack, stdout=subprocess.DEVNULL)
    proc.kill()
    proc.wait()
    deadline = time.time() + 10
    while any(map(_alive, pids)) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(map(_alive, pids))
    # They got SIGTERM (the parent-death signal) and wrote their interrupted summaries.
    for s in (1, 2):
        summary = json.loads((tmp_path / f"ToyTarget-v0__gaussian_T256__s{s}" / "summary.json").read_text())
        assert summary["status"] == "interrupted" and summary["signal"] == "SIGTERM"
    again = _sweep(tmp_path, "--methods", "gaussian", "--seeds", "1-3", pack=pack)
    assert "3 done, 0 skipped" in again.stdout


@pytest.mark.parametrize("pack", [1, 2])  # 2: seed 1's run is in use, seed 2 alone is trained
def test_a_rerun_never_moves_the_directory_of_a_live_trainer(tmp_path, pack):
    # A trainer that outlived its sweep (or another sweep's), writing seed 1's run.
    live = subprocess.Popen(
        [*FAKE.split(), *SPEC.trainer_args(tmp_path)], env=dict(os.environ, FAKE_SLEEP="60"),
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert "fake trainer" in live.stdout.readline()
        out = _sweep(tmp_path, "--methods", "gaussian", pack=pack)
        assert out.returncode == 1 and "1 done, 0 skipped, 1 failed" in out.stdout, out.stdout
        assert f"failed: {SPEC.run_id} (a live trainer holds {tmp_path / SPEC.run_id}" in out.stdout
        assert (tmp_path / SPEC.run_id).is_dir() and not (tmp_path / "aside").exists()
        assert live.poll() is None
    finally:
        live.terminate()
        live.wait()
    assert "1 done, 1 skipped" in _sweep(tmp_path, "--methods", "gaussian", pack=pack).stdout


def test_passthrough_arguments_name_the_runs_or_are_refused(capsys, tmp_path):
    base = ["table1", "--envs", "ToyTarget-v0", "--methods", "gaussian", "--seeds", "1", "--logdir"]
    base.append(str(tmp_path))
    assert sweep.main([*base, "--dry-run", "--", "--num-steps", "128", "--no-anneal-lr"]) == 0
    out = capsys.readouterr().out
    # Sorted by flag, so that the same arguments in another order name the same runs.
    assert "ToyTarget-v0__gaussian_no-anneal-lr_num-steps128__s1 --num-steps 128 --no-anneal-lr" in out
    assert sweep.main([*base, "--sigma-inits", "0.3", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "--sigma-init 0.3" in out and "--exp-name ToyTarget-v0__gaussian_sig0.3__s1" in out
    for extra, message in [
        (["--sigma-init", "0.3"], ("--sigma-init after `--` is a setting the sweep sets per run: use "
                                  "--sigma-inits")),
        (["--ent-coef", "0.01"], "use --methods"),
        (["--policy", "capg"], "use --methods"),
        (["--exp-name", "x"], "the sweep names every run"),
        (["128"], "cannot name the run for '128'"),
        (["--wrapper", "a/b"], "cannot name the run for --wrapper 'a/b'"),
        (["--num-steps", "1", "--num-steps", "2"], "--num-steps is given twice"),
    ]:  # fmt: skip
        with pytest.raises(SystemExit, match=re.escape(message)):
            sweep.main([*base, "--dry-run", "--", *extra])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--seeds", "5-1"], "--seeds 5-1: a range goes up, 5-1 is empty: write 1-5"),
        (["--seeds", "1-3,x"], "--seeds '1-3,x': 'x' is not an integer (e.g. 1-3 or 1,4,7)"),
        (["--ks", "1,two"], "--ks '1,two': 'two' is not a number"),
    ],
)
def test_bad_grid_values_are_one_line_errors(tmp_path, args, message):
    with pytest.raises(SystemExit, match=re.escape(message)):
        sweep.main(["table1", "--envs", "ToyTarget-v0", "--logdir", str(tmp_path), "--dry-run", *args])
    assert sweep.parse_list("-2-1,4", int) == [-2, -1, 0, 1, 4]  # a range may start below 0


@pytest.mark.parametrize(
    "extra",
    [["--dry-run"], ["--pack", "2"], ["-j", "2"], ["-j2"], ["--jobs=2"], ["--backend", "ray"],
     ["--num-steps", "128", "--time-limit", "1h"], ["--accept-provenance"], ["--redo-diverged"],
     ["--seeds", "1"]],
)  # fmt: skip
def test_sweep_options_after_the_double_dash_are_refused(tmp_path, extra):
    base = ["table1", "--envs", "ToyTarget-v0", "--seeds", "1", "--logdir", str(tmp_path)]
    with pytest.raises(
        SystemExit, match=r"is an option of the sweep, not of the trainer: put it before `--`"
    ):
        sweep.main([*base, "--", *extra])
    assert not any(tmp_path.iterdir())


def test_run_sweep_sh_dry_run_after_the_double_dash_starts_nothing(tmp_path):
    out = subprocess.run(
        ["bash", str(ROOT / "run_sweep.sh"), "table1", "--envs", "ToyTarget-v0", "--logdir", str(tmp_path),
         "--", "--dry-run"],
        env=dict(os.environ, PYTHON=sys.executable, TGPPO_TRAINER=FAKE), capture_output=True, text=True,
        check=False,
    )  # fmt: skip
    assert out.returncode == 1 and not any(tmp_path.iterdir()), out.stdout + out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        "--dry-run after `--` is an option of the sweep, not of the trainer: put it before `--` "
        "(what comes after `--` goes to every trainer call)"
    )


# --------------------------------------------------------------------------- --time-limit


def test_a_time_limit_that_no_pack_fits_starts_none_and_says_so(tmp_path):
    """No run of the env yet: a pack of 2 is estimated at 30 s and more, which 1 s cannot hold."""
    out = _sweep(tmp_path, "--time-limit", "1s", pack=2)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "time limit: 2 packs (4 runs) not started; rerun to continue" in out.stdout
    assert "summary: 0 done, 0 skipped" in out.stdout
    assert not (tmp_path / "logs").exists()
    out = _sweep(tmp_path, "--time-limit", "1h", pack=2)
    assert out.returncode == 0 and "4 done" in out.stdout and "time limit" not in out.stdout, out.stdout
    assert sweep.build_parser().parse_args(["table1", "--time-limit", "2h30m"]).time_limit == 9000


# --------------------------------------------------------------------------- packs


def _seeds(packs):
    return [(p.specs[0].method, p.specs[0].sigma_init, [s.seed for s in p.specs]) for p in packs]


def test_packs_are_consecutive_seeds_of_one_cell_in_chunks():
    preset = dataclasses.replace(sweep.PRESETS["table1"], methods=["gaussian", "tgaussian"],
                                 seeds=[1, 2, 3, 5, 6, 7, 8, 9], sigma_inits=[0.5, 1.0])  # fmt: skip
    specs = sweep.expand(preset, ["Hopper-v4"], 256)
    packs = sweep.make_packs(specs, 3)
    # A gap (no seed 4) ends a range, a range longer than 3 is cut from its low end; low seeds of every cell
    # first, as expand orders the runs.
    cells = [("gaussian", 0.5), ("gaussian", 1.0), ("tgaussian", 0.5), ("tgaussian", 1.0)]
    assert _seeds(packs) == [(*c, seeds) for seeds in ([1, 2, 3], [5, 6, 7], [8, 9]) for c in cells]
    assert collections.Counter(s for p in packs for s in p.specs) == collections.Counter(specs)  # each once
    assert _seeds(sweep.make_packs(specs[::-1], 8))[0] == ("tgaussian", 1.0, [5, 6, 7, 8, 9])  # given order
    assert [p.specs for p in sweep.make_packs(specs, 1)] == [(s,) for s in specs]
    # Another passthrough argument is another cell.
    other = [dataclasses.replace(s, extra=("--num-steps", "128")) for s in specs[:2]]
    assert len(sweep.make_packs([specs[0], other[0]], 8)) == 2


def test_a_pack_s_command_is_its_first_seed_s_with_num_seeds_and_a_seed_pattern(tmp_path):
    s1, s2, s3 = (dataclasses.replace(SPEC, seed=s) for s in (1, 2, 3))
    args = sweep.Pack((s1, s2, s3)).trainer_args(tmp_path)
    i = args.index("--num-seeds")
    assert args[i - 2 : i + 2] == ["--seed", "1", "--num-seeds", "3"]
    name = args[args.index("--exp-name") + 1]
    assert name == "ToyTarget-v0__gaussian_T256__s{seed}" and name.format(seed=2) == s2.run_id
    assert [a for a in args if a not in ("--num-seeds", "3")] == [*s1.trainer_args(tmp_path)[:-1], name]
    # One seed: exactly the command without packs.
    assert sweep.Pack((s2,)).trainer_args(tmp_path) == s2.trainer_args(tmp_path)
    assert "--num-seeds" not in s2.trainer_args(tmp_path) and s2.run_id in s2.trainer_args(tmp_path)
    assert sweep.log_path(tmp_path, sweep.Pack((s1, s2, s3))).name == "ToyTarget-v0__gaussian_T256__s1-3.log"
    assert sweep.log_path(tmp_path, sweep.Pack((s2,))) == sweep.log_path(tmp_path, s2)
    braced = dataclasses.replace(SPEC, env="My{x}-v0")  # the pattern keeps an env id's braces
    assert braced.name_pattern.format(seed=1) == braced.run_id == "My{x}-v0__gaussian_T256__s1"


def test_pack_must_be_positive(capsys):
    with pytest.raises(SystemExit):
        sweep.build_parser().parse_args(["table1", "--pack", "0"])
    assert "use 1 or more (1: one trainer process per run)" in capsys.readouterr().err


def test_a_packed_sweep_fails_and_resumes_per_seed(tmp_path, capsys):
    """Seeds 1-5 in one process; 2 and 3 fail and 5 diverges: only they are reported and rerun, the
    consecutive 2-3 in one process and 5 in another, with the command of a run without packs."""
    grid = ["--methods", "gaussian", "--seeds", "1-5"]
    first = _sweep(tmp_path, *grid, pack=5, env={"FAKE_FAIL_SEEDS": "2,3", "FAKE_DIVERGE_SEEDS": "5"})
    assert first.returncode == 1, first.stdout + first.stderr
    assert "5 runs: 0 already complete, 5 to run with 2 workers (1 trainer process of up to 5 seeds)\n" \
        in first.stdout  # fmt: skip
    assert len(re.findall(r"^\[\d/5\] ", first.stdout, re.MULTILINE)) == 5  # a progress line per seed
    assert "summary: 2 done, 0 skipped, 2 failed, 1 diverged, 0 interrupted" in first.stdout
    log = tmp_path / "logs" / "ToyTarget-v0__gaussian_T256__s1-5.log"
    for seed in (2, 3):  # each seed's result points to the pack's log, which has its error
        assert f"failed: ToyTarget-v0__gaussian_T256__s{seed} (exit code 1, RuntimeError: fake failure); " \
               f"log: {log}" in first.stdout  # fmt: skip
        assert f"fake failure of seed {seed}" in log.read_text()
    assert "diverged: ToyTarget-v0__gaussian_T256__s5 (exit code 1, {'quantity': 'parameters'" in first.stdout
    assert "--seed 1 --num-seeds 5" in log.read_text()
    statuses = [_status(tmp_path, f"ToyTarget-v0__gaussian_T256__s{s}") for s in range(1, 6)]
    assert statuses == ["complete", "failed", "failed", "complete", "diverged"]
    # The dry run lists the kept runs (the diverged one too) and the process of 2-3, in the grid's order;
    # with --redo-diverged, seed 5 is a process of its own, with the command of a run without packs.
    dry = ["table1", "--envs", "ToyTarget-v0", "--total-timesteps", "256", *grid, "--logdir", str(tmp_path)]
    assert sweep.main([*dry, "--trainer", FAKE, "--pack", "5", "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[0] for line in lines[:4]] == [
        "[complete]",
        sys.executable,
        "[complete]",
        "[diverged]",
    ]
    assert "--seed 2 --num-seeds 2 " in lines[1] and "--exp-name 'ToyTarget-v0__gaussian_T256__s{seed}'" \
        in lines[1]  # fmt: skip
    assert lines[4:] == ["2 runs to redo (the old ones go to aside/, never deleted): status 'failed': 2",
                         "5 runs (2 complete, 1 diverged, 2 to run in 1 trainer process)"]  # fmt: skip
    assert sweep.main([*dry, "--trainer", FAKE, "--pack", "5", "--dry-run", "--redo-diverged"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "--seed 5 --total-timesteps" in lines[3] and "--num-seeds" not in lines[3]
    assert "--exp-name ToyTarget-v0__gaussian_T256__s5" in lines[3]
    assert lines[-1] == "5 runs (2 complete, 3 to run in 2 trainer processes)"
    second = _sweep(tmp_path, *grid, pack=5)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "5 runs: 2 already complete, 1 diverged (kept: --redo-diverged reruns), 2 to run with 2 workers " \
        "(1 trainer process of up to 5 seeds)\n" in second.stdout  # fmt: skip
    assert "2 done, 2 skipped, 0 failed, 0 diverged, 0 interrupted, 1 kept diverged" in second.stdout
    assert {p.name for p in (tmp_path / "logs").iterdir()} == {
        f"ToyTarget-v0__gaussian_T256__s{s}.log" for s in ("1-5", "2-3")}  # fmt: skip
    kept = (tmp_path / "logs" / "ToyTarget-v0__gaussian_T256__s2-3.log").read_text()
    assert "--- the previous ToyTarget-v0__gaussian_T256__s3 is kept as" in kept
    assert sorted(p.name.split(".")[0][-2:] for p in (tmp_path / "aside").iterdir()) == ["s2", "s3"]
    third = _sweep(tmp_path, *grid, "--redo-diverged", pack=5)
    assert third.returncode == 0 and "1 done, 4 skipped" in third.stdout, third.stdout + third.stderr
    assert "--num-seeds" not in (tmp_path / "logs" / "ToyTarget-v0__gaussian_T256__s5.log").read_text()
    assert sorted(p.name.split(".")[0][-2:] for p in (tmp_path / "aside").iterdir()) == ["s2", "s3", "s5"]
    assert "0 done, 5 skipped" in _sweep(tmp_path, *grid, pack=5).stdout


def test_a_seed_whose_directory_cannot_be_cleared_splits_its_pack(tmp_path, monkeypatch):
    def read_only(logdir, spec):
        if spec.seed == 2:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(logdir / spec.run_id))

    monkeypatch.setattr(sweep, "set_aside", read_only)
    specs = [dataclasses.replace(SPEC, seed=s) for s in (1, 2, 3)]
    results = sweep.run_all(specs, sweep.LocalBackend(FAKE.split(), tmp_path), 1, log=lambda *_: None, pack=3)
    assert sorted((r.spec.seed, r.status) for r in results) == [(1, "done"), (2, "failed"), (3, "done")]
    # Seeds 1 and 3 are no range: two processes, each with a run's command and log.
    logs = sorted(p.name for p in (tmp_path / "logs").iterdir())
    assert logs == [f"ToyTarget-v0__gaussian_T256__s{s}.log" for s in (1, 3)]
    assert all(r.log.exists() for r in results if r.status == "done")


def test_real_trainer_run_on_toy_task_then_table(tmp_path):
    args = "table1 --envs ToyTarget-v0 --methods sa-tgaussian --seeds 1 --total-timesteps 512 -j 1"
    cmd = [*SWEEP, *args.split(), "--logdir", str(tmp_path)]
    cmd += ["--", "--num-steps", "128"]  # one tiny rollout per update
    env = {k: v for k, v in os.environ.items() if k != "TGPPO_TRAINER"}
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=False)
    log = next((tmp_path / "logs").glob("*.log")).read_text()
    assert first.returncode == 0, first.stdout + log
    run_dir = tmp_path / "ToyTarget-v0__sa-tgaussian_T512_num-steps128__s1"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["global_step"] >= 512
    assert (run_dir / "episodes.csv").exists() and (run_dir / "updates.csv").exists()
    # The trainer records the provenance that the sweep finds here.
    dirty = sweep.here_provenance()["dirty"]
    assert runlog.provenance_differences(summary["provenance"], HERE) == (["dirty tree"] if dirty else [])
    cmd[cmd.index("--") : cmd.index("--")] = ACCEPT_IF_DIRTY
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert "0 done, 1 skipped" in again.stdout, again.stdout + again.stderr
    from plots import data

    runs, incomplete = data.load_runs([tmp_path])
    assert [r.label for r in runs] == ["SA-TGaussian"] and not incomplete
    assert data.seed_curves(runs, "updates", "aBAR_rollout") is not None


def test_closing_the_local_backend_leaves_no_trainer_running(tmp_path, monkeypatch):
    """close() after an error in the sweep itself: a trainer still running is stopped and writes its
    interrupted summary (after a normal end there is none to stop)."""
    monkeypatch.setenv("FAKE_SLEEP", "60")
    monkeypatch.setattr(sweep, "GRACE_SECONDS", 10.0)
    backend = sweep.LocalBackend(FAKE.split(), tmp_path)
    worker = threading.Thread(target=backend.run, args=(sweep.Pack((SPEC,)),))
    worker.start()
    deadline = time.time() + 30
    while not backend._procs and time.time() < deadline:
        time.sleep(0.05)
    (proc,) = backend._procs.values()
    log = sweep.log_path(tmp_path, SPEC)
    while "fake trainer" not in (log.read_text() if log.exists() else "") and time.time() < deadline:
        time.sleep(0.05)  # its handlers are installed once it says so
    backend.close()
    worker.join(timeout=30)
    assert proc.poll() is not None
    summary = json.loads((tmp_path / SPEC.run_id / "summary.json").read_text())
    assert summary["status"] == "interrupted"
