"""A head is one class, registered once: a new one, with a hyperparameter of its own, trains, sweeps and
plots with no other edit."""

import contextlib
import io
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import registry_probe
import torch

import ppo_continuous as pc
from plots import data, make_figures, table1
from policies import (
    HEADS,
    GaussianHead,
    Head,
    Hyperparameter,
    heads_table,
    hyperparameters,
    make_head,
    register_head,
)
from tgppo import runlog, sweep, variants

ROOT = Path(__file__).resolve().parents[1]
PROBE = registry_probe.NAME
# the trainer, with the probe registered first (its flags come from the registry at import)
TRAINER = [sys.executable, str(Path(registry_probe.__file__).resolve())]


@pytest.fixture
def probe():
    registry_probe.register()
    yield PROBE
    registry_probe.unregister()


def trainer_help() -> str:
    env = {**os.environ, "COLUMNS": "200", "PYTHONPATH": str(ROOT)}
    return subprocess.run([*TRAINER, "--help"], capture_output=True, text=True, env=env, check=True).stdout


def test_a_registered_head_with_a_hyperparameter_of_its_own_trains_sweeps_and_plots(probe, tmp_path, capsys):
    # the head itself, through the same interface as the others, its hyperparameter passed by make_head
    head = make_head(probe, 2, probe_shift=0.25, k=3.0)  # k: another head's, not the probe's
    out = torch.zeros(4000, 2)
    x = head.sample(out)
    assert abs(x.mean().item() - 0.25) < 0.05 and abs(x.std().item() - math.sqrt(2) * 0.5) < 0.05
    draws = head.numpy_sampler()(out.numpy(), np.random.default_rng(0))
    assert draws.dtype == np.float32 and abs(draws.std() - math.sqrt(2) * 0.5) < 0.05
    assert "probe_shift" in hyperparameters() and "k" in hyperparameters()

    # the trainer's flag, from the class
    help_text = trainer_help()
    assert (
        "--probe-shift FLOAT" in help_text and "shift of the probe's location (registry-probe)" in help_text
    )

    # the sweep's grid axis: the table1 preset takes the head from the registry (in_table1), and only the
    # head that declares probe_shift is multiplied by it and named by it
    logdir = tmp_path / "runs"
    grid = f"table1 --envs ToyTarget-v0 --seeds 1 --probe-shifts 0,0.25 --logdir {logdir}".split()
    assert sweep.main([*grid, "--dry-run", "--pack", "1"]) == 0
    printed = capsys.readouterr().out
    assert printed.count(f"--policy {probe}") == 2 and f"{len(variants.TABLE1_METHODS) + 1} runs" in printed
    [shifted] = [line for line in printed.splitlines() if "--probe-shift 0.25" in line]
    assert "--exp-name ToyTarget-v0__registry-probe_probeshift0.25__s1" in shifted
    assert printed.count("--probe-shift") == 2  # the probe's two runs; no other head takes it
    assert "--probe-shifts PROBE_SHIFTS" in sweep.build_parser().format_help()

    # the sweep runs it: the trainer takes the sweep's flags, and the summary records the value
    cells = f"--methods gaussian,{probe} --total-timesteps 2048 --pack 1 -j 1 --accept-provenance".split()
    extra = ["--", "--num-steps", "256", "--num-minibatches", "4"]
    handlers = {
        sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)
    }  # the sweep sets its own
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            assert sweep.main([*grid, *cells, "--trainer", " ".join(TRAINER), *extra]) == 0
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    summaries = {p.parent.name: json.loads(p.read_text()) for p in logdir.glob("*/summary.json")}
    name = "ToyTarget-v0__registry-probe_probeshift0.25_T2048_num-minibatches4_num-steps256__s1"
    default, gaussian = (
        name.replace("_probeshift0.25", ""),
        name.replace(f"{PROBE}_probeshift0.25", "gaussian"),
    )
    assert sorted(summaries) == sorted([name, default, gaussian])
    s = summaries[name]
    assert s["status"] == "complete" and s["probe_shift"] == 0.25 and (s["k"], s["d_min"]) == (2.0, 0.01)
    assert variants.method_label(s) == "RegistryProbe"
    assert variants.variant_of(s).hyperparameter("probe_shift") == 0.25

    # the plots: its variants apart (the shifted run is not Table 1's setting), a Table 1 column and a curve
    runs, _ = data.load_runs([logdir])
    shifts = {r.variant.hyperparameter("probe_shift") for r in runs if r.label == "RegistryProbe"}
    assert shifts == {0.0, 0.25}
    assert all(r.settings == ("num-minibatches4", "num-steps256") for r in runs)  # no probeshift0.25 in them
    out_dir = tmp_path / "plots"
    with contextlib.redirect_stdout(io.StringIO()):
        assert table1.main([str(logdir), "--out", str(out_dir), "--total-timesteps", "2048"]) == 0
        make_figures.main([str(logdir), "--out", str(out_dir), "--only", "fig7"])
    md = (out_dir / "table1.md").read_text()
    assert "RegistryProbe" in md and f"{summaries[default]['final_return']:.4g}"[:4] in md
    assert (out_dir / "fig7_learning_curves.png").stat().st_size > 0
    assert "| `registry-probe` | RegistryProbe (a test's) |" in heads_table()

    # its action std is its own (Head's generic one), not the clipped normal's it would have inherited
    head = make_head(probe, 1)
    zero = torch.zeros(1, 1)
    generic = Head.action_std(head, zero)
    assert torch.equal(head.action_std(zero), generic)
    assert abs(generic.item() - GaussianHead.action_std(make_head("gaussian", 1), zero).item()) > 0.05


def test_readme_lists_every_registered_head():
    """README's table of heads is the registry's (policies.heads_table())."""
    readme = (ROOT / "README.md").read_text()
    assert heads_table() in readme


def test_a_head_and_its_hyperparameters_have_one_name_each(probe):
    with pytest.raises(ValueError, match="already registered"):
        register_head("gaussian")(registry_probe.RegistryProbeHead)
    with pytest.raises(TypeError, match="Head subclass"):
        register_head("x")(object)

    class Twin(GaussianHead):  # declares probe_shift again, otherwise: a second flag of one name
        label = "RegistryTwin"
        hyperparameters: ClassVar = {"probe_shift": Hyperparameter(1.0, "another shift")}

    class BadName(GaussianHead):
        label = "RegistryBadName"
        hyperparameters: ClassVar = {"Shift-2": Hyperparameter(1.0, "a name that is no flag")}

    with pytest.raises(ValueError, match="another head's already"):
        register_head("registry-twin")(Twin)
    with pytest.raises(ValueError, match="lower-case letters"):
        register_head("registry-bad-name")(BadName)
    assert "registry-twin" not in HEADS and "registry-bad-name" not in HEADS

    class Heir(
        registry_probe.RegistryProbeHead
    ):  # shares its parent's hyperparameter (one flag), not in_table1
        pass

    with pytest.raises(ValueError, match="needs a label of its own"):
        register_head("registry-heir")(Heir)
    Heir.label = "RegistryHeir"
    try:
        register_head("registry-heir")(Heir)
        assert list(hyperparameters()).count("probe_shift") == 1
        assert (
            HEADS[PROBE].in_table1 and not Heir.in_table1 and "registry-heir" not in variants.TABLE1_METHODS
        )
    finally:
        del HEADS["registry-heir"]

    class Clash(GaussianHead):
        label = "RegistryClash"
        hyperparameters: ClassVar = {"learning_rate": Hyperparameter(1.0, "named as a trainer flag")}

    try:
        register_head("registry-clash")(Clash)
        with pytest.raises(ValueError, match="trainer's own flags: learning_rate"):
            pc.with_head_hyperparameters(pc.Args.__bases__[0])
    finally:
        del HEADS["registry-clash"]
    with pytest.raises(TypeError, match="no head declares: shift"):
        make_head("gaussian", 1, shift=1.0)


def test_the_methods_and_presets_follow_the_registry(probe):
    """Every head is a method; Table 1's are the heads that say so, in registry order, then GEntmax, then the
    others; a preset of Table 1 is swept from the same list, but at a sigma_init a head cannot take."""
    heads = dict(HEADS)
    assert set(heads) <= set(variants.METHODS) and variants.METHODS["gentmax"].policy == "gaussian"
    table = [n for n, c in heads.items() if c.in_table1]
    assert list(variants.TABLE1_METHODS) == table and PROBE in table
    assert list(variants.METHODS)[: len(table) + 1] == [*table, "gentmax"]
    assert list(variants.TABLE1_LABELS) == [heads[n].label for n in table]
    assert list(variants.LABELS) == [m.label for m in variants.METHODS.values()]
    assert len(set(variants.LABELS)) == len(variants.LABELS)
    swept = sweep.expand(sweep.PRESETS["table1"], ["Hopper-v4"], 1000, log=lambda *_: None)
    assert {s.method for s in swept} == set(table)
    notes = []
    swept = sweep.expand(sweep.PRESETS["table1-sigma1"], ["Hopper-v4"], 1000, log=notes.append)
    sigma1 = {s.method for s in swept}
    assert sigma1 == {n for n in table if heads[n].max_sigma_init > 1.0} and "beta" not in sigma1
    assert notes == ["note: leaving out beta at sigma_init 1: its head takes sigma_init < 0.5774 only"]


def test_a_summary_s_own_hyperparameters_are_numbers_and_a_missing_one_is_its_default(probe, tmp_path):
    """read_summary checks the head's own hyperparameters (a new head's from its class alone), and gives a
    summary older than one of them that one at its default, as the plots read it; other heads' do not
    apply (a Gaussian run's summary needs no k)."""
    settings = {"env": "ToyTarget-v0", "seed": 1, "total_timesteps": 2048, "sigma_init": 0.5, "ent_coef": 0.0}

    def read(policy, **fields):
        (tmp_path / "summary.json").write_text(json.dumps({**settings, "policy": policy, **fields}))
        return runlog.read_summary(tmp_path)

    assert "k" not in read("gaussian")
    assert read("sa-tgaussian", k=3.0)["k"] == 3.0 and read("sa-tgaussian", k=3.0)["d_min"] == 0.01
    with pytest.raises(runlog.BadSummary, match=r"lacks \(or mistypes\) d_min$"):
        read("sa-tgaussian", k=2.0, d_min="0.01")
    assert read(PROBE)["probe_shift"] == 0.0 and read(PROBE, probe_shift=0.25)["probe_shift"] == 0.25
    with pytest.raises(runlog.BadSummary, match="probe_shift"):
        read(PROBE, probe_shift="0.25")
    assert variants.variant_of(read(PROBE)).hyperparameter("probe_shift") == 0.0


def test_a_diverged_run_of_another_head_is_redone_not_a_crash(tmp_path):
    """The resume check reads a diverged run's settings with what the spec expects, which a run of another
    head need not hold (a Gaussian summary without k, for an SA-TGaussian cell)."""
    spec = sweep.RunSpec("ToyTarget-v0", "sa-tgaussian", 1, 0.5, 256)
    (tmp_path / spec.run_id).mkdir()
    summary = {**spec.settings(), "policy": "gaussian", "status": "diverged", "global_step": 128}
    del summary["k"], summary["d_min"]
    (tmp_path / spec.run_id / "summary.json").write_text(json.dumps(summary))
    state = sweep.run_state(tmp_path, spec)
    assert (state.action, state.reason) == ("redo", "policy 'gaussian', not 'sa-tgaussian'")
