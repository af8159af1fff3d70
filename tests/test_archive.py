"""plots.archive: a finished run's CSVs thinned and xz-compressed for committing, plain CSVs that the plots
and any other CSV reader read as written."""

from __future__ import annotations

import csv
import gzip
import io
import lzma
import shutil
from pathlib import Path

import numpy as np
import pytest
from synthetic_runs import write_run, write_trainer_csvs

from plots import archive, data, make_figures, table1
from tgppo.runlog import EPISODE_FIELDS, UPDATE_FIELDS

# float32 in the trainer's updates.csv: all but the steps, the learning rate (float64) and SPS (integers)
FLOAT32 = [c for c in UPDATE_FIELDS if c not in ("global_step", "learning_rate", "SPS")]
RTOL = 5e-7  # the lossy columns' rounding to archive.DIGITS significant digits
COMMITTED = Path(__file__).resolve().parents[1] / "results" / "full" / "runs"  # this checkout's grid


def _text(path):
    with data.open_csv(path) as f:
        return f.read()


def _table(text):
    return data.read_table(io.StringIO(text, newline=""))


def _assert_same_values(name, a: dict, b: dict):
    """Every column bit for bit (NaN as NaN), the lossy columns within their rounding."""
    assert a.keys() == b.keys()
    for key, values in a.items():
        if (name, key) in archive.LOSSY:
            np.testing.assert_allclose(b[key], values, rtol=RTOL, atol=0, err_msg=key)
        else:
            np.testing.assert_array_equal(b[key], values, err_msg=key)


def _third_party(path) -> dict[str, np.ndarray]:
    """The columns as a reader that knows nothing of plots.archive gets them (pandas is not installed:
    the csv module and float(), as pandas.read_csv parses a decimal)."""
    with (lzma.open if path.suffix == ".xz" else open)(path, "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    return {key: np.array([float(r[key]) for r in rows]) for key in rows[0]}


@pytest.fixture
def trainer_run(tmp_path):
    run = write_run(tmp_path / "runs" / "HalfCheetah-v4__gaussian__s1", "HalfCheetah-v4", "gaussian", 1)
    return write_trainer_csvs(run)


@pytest.mark.parametrize("name", ["updates.csv", "episodes.csv"])
def test_thinning_is_lossless_but_for_the_rounded_columns_and_the_trainers_form_comes_back(trainer_run, name):
    text = _text(trainer_run / name)
    thin = archive.thin_text(name, text)
    assert len(thin) < 0.8 * len(text)
    fields, before, bad = _table(text)
    thin_fields, after, thin_bad = _table(thin)
    assert fields == thin_fields == (UPDATE_FIELDS if name == "updates.csv" else EPISODE_FIELDS)
    assert not bad and not thin_bad
    _assert_same_values(name, before, after)
    plain = archive.plain_text(thin)  # the trainer's own text, to the byte, but for the rounded columns
    if name == "updates.csv":
        assert plain == text
    else:
        for old, new in zip(text.splitlines(), plain.splitlines(), strict=True):
            (step, _, length, _), (new_step, _, new_length, _) = old.split(","), new.split(",")
            assert (step, length) == (new_step, new_length)


def test_float32_columns_hold_the_shortest_decimal_of_each_float32_value(trainer_run):
    text = _text(trainer_run / "updates.csv")
    thin = archive.thin_text("updates.csv", text)
    header, *rows = thin.splitlines()
    assert header.split(",") == [f'"{c}"' if c in FLOAT32 else c for c in UPDATE_FIELDS]
    old = [line.split(",") for line in text.splitlines()[1:]]
    for j, column in enumerate(UPDATE_FIELDS):
        for line, before in zip(rows, old, strict=True):
            new, was = line.split(",")[j], before[j]
            if column not in FLOAT32:
                assert new == was  # integers and the float64 learning rate stay as the trainer wrote them
                continue
            value = float(was)
            assert new == str(np.float32(value)) and len(new) <= len(was)  # numpy's shortest float32 repr
            assert np.float64(np.float32(float(new))) == value or np.isnan(value)  # reads back bit-equal


def test_the_return_and_abar_are_the_shortest_decimals_of_their_7_digits(trainer_run):
    text = _text(trainer_run / "episodes.csv")
    rows = [line.split(",") for line in archive.thin_text("episodes.csv", text).splitlines()[1:]]
    old = [line.split(",") for line in text.splitlines()[1:]]
    for row, was in zip(rows, old, strict=True):
        assert (row[0], row[2]) == (was[0], was[2])  # the steps and lengths as the trainer wrote them
        for j in (1, 3):  # return, aBAR
            value = float(was[j])
            assert row[j] == repr(float(f"{value:.7g}")) and abs(float(row[j]) - value) <= RTOL * abs(value)
            assert "e" not in row[j] or abs(value) < 1e-4
    assert (
        archive.rounded(0.04616666666666667) == 0.04616667
        and repr(archive.rounded(4123.4567891)) == "4123.457"
    )


def test_any_csv_reader_gets_the_plots_numbers(tmp_path, trainer_run):
    """The archived files are plain CSVs: a reader that knows nothing of plots.archive (the header's
    quoted names are names, every field a decimal) gets the numbers plots.data reads, the float32 columns
    as decimals that cast to float32 give the same float32 values."""
    assert archive.main([str(trainer_run.parent)]) == 0
    for name in archive.CSVS:
        path = trainer_run / f"{name}.xz"
        ours, theirs = data._read_csv(trainer_run / name), _third_party(path)
        assert list(theirs) == (UPDATE_FIELDS if name == "updates.csv" else EPISODE_FIELDS)
        for key, values in ours.items():
            got = theirs[key].astype(np.float32).astype(np.float64) if key in FLOAT32 else theirs[key]
            np.testing.assert_array_equal(got, values, err_msg=key)
            if key in FLOAT32:
                np.testing.assert_allclose(theirs[key], values, rtol=6e-8, atol=0)


def test_the_plots_read_archived_runs_as_the_unarchived(tmp_path, trainer_run):
    archived = shutil.copytree(trainer_run.parent, tmp_path / "archived")
    assert archive.main([str(archived)]) == 0
    assert not (archived / trainer_run.name / "episodes.csv").exists()
    [a], _ = data.load_runs([trainer_run.parent])
    [b], _ = data.load_runs([archived])
    for name in archive.CSVS:
        source = name.split(".")[0]
        assert len(getattr(a, source)["global_step"]) > 10
        _assert_same_values(name, getattr(a, source), getattr(b, source))


def test_archive_is_idempotent_and_the_same_bytes_anywhere(tmp_path, trainer_run):
    other = shutil.copytree(trainer_run.parent, tmp_path / "elsewhere" / "runs")
    assert archive.main([str(trainer_run.parent)]) == 0
    first = {n: (trainer_run / f"{n}.xz").read_bytes() for n in archive.CSVS}
    for n, raw in first.items():
        assert raw[:6] == b"\xfd7zXZ\x00"  # xz: no file name, no time
        assert archive.thin_text(n, lzma.decompress(raw).decode()) == lzma.decompress(raw).decode()
    mtimes = {n: (trainer_run / f"{n}.xz").stat().st_mtime_ns for n in archive.CSVS}
    assert archive.main([str(trainer_run.parent)]) == 0
    assert {n: (trainer_run / f"{n}.xz").stat().st_mtime_ns for n in archive.CSVS} == mtimes  # not rewritten
    assert archive.main([str(other)]) == 0
    for n, raw in first.items():
        elsewhere = other / trainer_run.name / f"{n}.xz"
        assert (trainer_run / f"{n}.xz").read_bytes() == raw == elsewhere.read_bytes()


def test_archiving_again_reads_no_archived_csv(trainer_run, monkeypatch, capsys):
    """A watcher archives its logdir every few minutes: a run archived already costs no thinning or
    xz, and is listed as before."""
    assert archive.main([str(trainer_run.parent)]) == 0
    listed = capsys.readouterr().out

    def boom(*args):
        raise AssertionError("an archived run was read again")

    monkeypatch.setattr(archive, "thin_text", boom)
    monkeypatch.setattr(archive, "xz_bytes", boom)
    monkeypatch.setattr(archive, "open_csv", boom)
    assert archive.main([str(trainer_run.parent)]) == 0
    assert capsys.readouterr().out == listed != ""


def test_gzipped_runs_become_xz_and_the_listing_names_the_deleted_files(tmp_path, capsys):
    """Runs committed gzipped (the trainer's text) are converted: the .gz deleted and listed, so that
    `xargs git add` stages their removal, and read as the plain runs."""
    runs, plain = tmp_path / "runs", tmp_path / "plain"
    for seed in (1, 2):
        run = write_trainer_csvs(
            write_run(plain / f"HalfCheetah-v4__gaussian__s{seed}", "HalfCheetah-v4", "gaussian", seed)
        )
        shutil.copytree(run, runs / run.name)
    for seed in (1, 2):
        run = runs / f"HalfCheetah-v4__gaussian__s{seed}"
        for name in archive.CSVS:
            (run / f"{name}.gz").write_bytes(gzip.compress(_text(run / name).encode(), mtime=0))
            (run / name).unlink()
    assert archive.main([str(runs)]) == 0
    listed = capsys.readouterr().out.split()
    assert listed == [
        str(runs / f"HalfCheetah-v4__gaussian__s{s}" / n)
        for s in (1, 2)
        for n in ("summary.json", "episodes.csv.xz", "updates.csv.xz", "episodes.csv.gz", "updates.csv.gz")
    ]
    assert not list(runs.rglob("*.gz"))
    a, b = (sorted(data.load_runs([d])[0], key=lambda r: r.seed) for d in (plain, runs))
    for x, y in zip(a, b, strict=True):
        _assert_same_values("episodes.csv", x.episodes, y.episodes)
        _assert_same_values("updates.csv", x.updates, y.updates)
    assert archive.main([str(runs)]) == 0  # again: the .xz only, unchanged
    assert len(capsys.readouterr().out.split()) == 6


def test_a_csv_in_two_forms_is_refused_before_any_change(tmp_path, trainer_run, capsys):
    other = write_trainer_csvs(
        write_run(trainer_run.parent / "Hopper-v4__gaussian__s1", "Hopper-v4", "gaussian", 1)
    )
    text = _text(other / "updates.csv")
    (other / "updates.csv.gz").write_bytes(gzip.compress(text.encode(), mtime=0))
    before = {p: p.read_bytes() for p in sorted(trainer_run.parent.rglob("*.csv*"))}
    with pytest.raises(SystemExit, match=r"^error: .*Hopper-v4__gaussian__s1 holds updates.csv in 2 forms, "):
        archive.main([str(trainer_run.parent)])
    assert {p: p.read_bytes() for p in sorted(trainer_run.parent.rglob("*.csv*"))} == before
    assert capsys.readouterr().out == ""


def _outputs(runs, out, figures="fig5,fig7"):
    """Table 1 and the figures of the runs, as the commands write them: {file name: bytes}."""
    assert table1.main([str(runs), "--out", str(out), "--reps", "200"]) == 0
    assert make_figures.main([str(runs), "--out", str(out), "--only", figures]) == 0
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


@pytest.mark.skipif(not COMMITTED.is_dir(), reason="needs the checkout's results/full/runs")
def test_the_committed_runs_are_their_own_archive_and_their_table_and_figures_the_trainers(
    tmp_path, monkeypatch, capsys
):
    """The committed HalfCheetah runs of Gaussian and CAPG, written back in the trainer's form (gzipped, as
    runs were committed before archiving): archiving gives the committed .csv.xz to the byte, and Table 1,
    Fig. 5 and Fig. 7 (the PDFs with SOURCE_DATE_EPOCH) are the same bytes from either form."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    runs = tmp_path / "runs"
    committed = {}
    for method in ("gaussian", "capg"):
        for run in sorted(COMMITTED.glob(f"HalfCheetah-v4__{method}__s*")):
            (runs / run.name).mkdir(parents=True)
            shutil.copy(run / "summary.json", runs / run.name)
            for name in archive.CSVS:
                committed[run.name, name] = (run / f"{name}.xz").read_bytes()
                text = archive.plain_text(lzma.decompress(committed[run.name, name]).decode())
                (runs / run.name / f"{name}.gz").write_bytes(gzip.compress(text.encode(), mtime=0))
    assert len(list(runs.iterdir())) == 20
    before = _outputs(runs, tmp_path / "before")
    assert archive.main([str(runs)]) == 0
    assert not list(runs.rglob("*.gz"))
    assert {(r, n): (runs / r / f"{n}.xz").read_bytes() for r, n in committed} == committed
    after = _outputs(runs, tmp_path / "after")
    capsys.readouterr()
    assert before.keys() == after.keys() and len(before) == 7  # table1.{md,csv,tex}, two PNG and PDF
    assert before == after


def test_archive_compresses_only_finished_runs_and_lists_their_files(tmp_path, capsys):
    done = write_run(tmp_path / "done", "Hopper-v4", "gaussian", 1)
    running = write_run(tmp_path / "running", "Hopper-v4", "gaussian", 2, status="interrupted")
    before = data.load_runs([tmp_path])[0][0].episodes["return"]
    assert archive.main([str(tmp_path)]) == 0
    listed = capsys.readouterr().out.split()
    assert listed == [str(done / n) for n in ("summary.json", "episodes.csv.xz", "updates.csv.xz")]
    assert not (done / "episodes.csv").exists() and (running / "episodes.csv").exists()
    np.testing.assert_allclose(data.load_runs([tmp_path])[0][0].episodes["return"], before, rtol=RTOL, atol=0)


def test_a_csv_that_cannot_be_thinned_is_compressed_as_it_is(tmp_path, capsys):
    run = write_run(tmp_path / "r", "Hopper-v4", "gaussian", 1)
    text = _text(run / "episodes.csv") + "9000,abc,32,0.1\r\n"
    (run / "episodes.csv").write_text(text, newline="")
    assert archive.main([str(tmp_path)]) == 0
    assert _text(run / "episodes.csv.xz") == text
    assert "episodes.csv: not thinned: 1 malformed row(s): line" in capsys.readouterr().err


def test_plain_prints_the_trainers_form(tmp_path, trainer_run, capsys):
    text = _text(trainer_run / "updates.csv")
    assert archive.main([str(trainer_run.parent)]) == 0
    capsys.readouterr()
    assert archive.main(["--plain", str(trainer_run / "updates.csv.xz")]) == 0
    assert capsys.readouterr().out == text
