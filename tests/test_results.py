"""The committed reduced reproduction (results/) is what the scripts make from its runs."""

import re
from pathlib import Path

import pytest

from plots import table1

RESULTS = Path(__file__).resolve().parent.parent / "results"


@pytest.mark.skipif(not (RESULTS / "runs").is_dir(), reason="no committed results")
def test_committed_table_matches_what_the_script_makes(tmp_path):
    table1.main([str(RESULTS / "runs"), "--out", str(tmp_path)])
    for name in ("table1.md", "table1.csv", "table1.tex"):
        assert (tmp_path / name).read_text() == (RESULTS / name).read_text(), name


@pytest.mark.skipif(not (RESULTS / "runs").is_dir(), reason="no committed results")
def test_committed_summaries_carry_no_machine_paths():
    """run_dir is relative to --logdir: a committed summary says nothing of the machine it ran on."""
    import json

    summaries = sorted((RESULTS / "runs").glob("*/summary.json"))
    assert summaries
    for p in summaries:
        s = json.loads(p.read_text())
        assert s["run_dir"] == p.parent.name, p
        assert not [v for v in s.values() if isinstance(v, str) and v.startswith(("/", "~"))], p


@pytest.mark.skipif(not (RESULTS / "full" / "runs").is_dir(), reason="no committed 1M-step runs")
def test_results_of_two_budgets_are_refused_and_the_reduced_budget_gives_the_committed_table(
    tmp_path, capsys
):
    """results/ holds the reduced 300k-step runs and the 1M-step full grid: never one table."""
    assert table1.main([str(RESULTS), "--out", str(tmp_path / "both")]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert re.fullmatch(
        rf"error: the runs mix 2 budgets, total_timesteps 300000 \(\d+ runs, in {re.escape(str(RESULTS / 'runs'))}\), "
        rf"1000000 \(\d+ runs, in {re.escape(str(RESULTS / 'full' / 'runs'))}\): choose one with --total-timesteps N "
        rf"or give one directory \(.*\)",
        line,
    ), line
    assert not (tmp_path / "both").exists()
    table1.main([str(RESULTS), "--out", str(tmp_path), "--total-timesteps", "300000"])
    for name in ("table1.md", "table1.csv"):
        assert (tmp_path / name).read_text() == (RESULTS / name).read_text(), name


@pytest.mark.skipif(not (RESULTS / "full" / "runs").is_dir(), reason="no committed 1M-step runs")
def test_committed_full_grid_table_is_what_its_finished_runs_give(tmp_path):
    """results/full/table1.* are Table 1 of the full grid's runs committed so far: those plots.archive
    readied (episodes.csv.xz), never a run still training or interrupted beside them in a checkout."""
    full = RESULTS / "full"
    finished = sorted(p.parent for p in (full / "runs").glob("*/episodes.csv.xz"))
    assert finished
    table1.main([*map(str, finished), "--out", str(tmp_path)])
    assert "Left out" not in (tmp_path / "table1.md").read_text()  # which would name this machine's paths
    for name in ("table1.md", "table1.csv", "table1.tex"):
        assert (tmp_path / name).read_text() == (full / name).read_text(), name
