"""The committed reduced reproduction (results/) is what the scripts make from its runs."""

import re
from pathlib import Path

import pytest

from plots import probe, table1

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
def test_results_of_several_budgets_are_refused_and_the_reduced_budget_gives_the_committed_table(
    tmp_path, capsys
):
    """results/ holds the reduced 300k-step runs, the 1M-step full grid and the 3M-step probe: never one
    table, and the refusal names each budget's directory."""
    places = {
        300_000: RESULTS / "runs",
        1_000_000: RESULTS / "full" / "runs",
        3_000_000: RESULTS / "probe" / "runs",
    }
    present = {b: d for b, d in places.items() if any(d.glob("*/summary.json"))}
    assert table1.main([str(RESULTS), "--out", str(tmp_path / "both")]) == 2
    [line] = capsys.readouterr().err.splitlines()
    described = ", ".join(rf"{b} \(\d+ runs, in {re.escape(str(d))}\)" for b, d in sorted(present.items()))
    assert re.fullmatch(
        rf"error: the runs mix {len(present)} budgets, total_timesteps {described}: "
        rf"choose one with --total-timesteps N or give one directory \(.*\)",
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


@pytest.mark.skipif(not (RESULTS / "probe" / "probe.md").is_file(), reason="no committed probe")
def test_committed_probe_table_is_what_its_finished_runs_give(tmp_path):
    """results/probe/probe.md is plots.probe of the probe's runs committed so far (their episodes.csv.xz:
    plots.archive readied them), beside the full grid's."""
    finished, grid = (
        sorted(p.parent for p in (RESULTS / d / "runs").glob("*/episodes.csv.xz")) for d in ("probe", "full")
    )
    assert finished
    assert probe.main([*map(str, finished), "--beside", *map(str, grid), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "probe.md").read_text() == (RESULTS / "probe" / "probe.md").read_text()


@pytest.mark.skipif(not (RESULTS / "full" / "table1.md").is_file(), reason="no committed full-grid table")
def test_readmes_table1_beside_the_paper_is_the_committed_one():
    """README's Results quote the full grid's Table 1 beside the paper's: line for line the committed one."""
    lines = (RESULTS / "full" / "table1.md").read_text().splitlines()
    start = lines.index(
        "## Final return, sigma_init = 0.5: beside the paper's Table 1 (ours / the paper's mean)"
    )
    table = lines[start + 2 : lines.index("", start + 2)]
    readme = (RESULTS.parent / "README.md").read_text()
    assert "\n".join(table) in readme


@pytest.mark.skipif(not (RESULTS / "probe" / "probe.md").is_file(), reason="no committed probe")
def test_readmes_probe_table_is_the_committed_one():
    """README's budget probe quotes results/probe/probe.md's table: line for line, every row of it."""
    lines = (RESULTS / "probe" / "probe.md").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| task | method |"))
    table = lines[start : lines.index("", start)]
    assert len(table) > 2
    readme = (RESULTS.parent / "README.md").read_text()
    assert "\n".join(table) in readme
