"""Ready a logdir's finished runs for committing: thin their CSVs, compress them with xz, list their files.

    python -m plots.archive results/full/runs | xargs git add
    python -m plots.archive --plain RUN/episodes.csv.xz > episodes.csv     # the trainer's form

A finished run is one whose summary.json says complete or diverged (a sweep keeps both: variants'
statuses); its episodes.csv and updates.csv, plain or gzipped (.csv.gz, as runs were committed before),
become thinned .csv.xz (XZ_PRESET: an xz file holds no name or time, so the same bytes on every rerun),
so that the 640 runs of the full grid stay within results/'s 60 MB (README: the estimate). The old file
is deleted, and the list on stdout names the files a commit needs: summary.json, the .csv.xz and every
.csv.gz this call deleted (`git add` of a deleted tracked path stages its removal). Runs still training,
interrupted or failed are left as they are and not listed: only finished runs are committed. A run that
holds a CSV in two forms (episodes.csv and episodes.csv.gz, say) is refused, and nothing is archived.
Archiving again is a no-op, byte for byte, that reads no .csv.xz: one is this module's output, which thins
to itself, so a campaign's watcher that archives its logdir every few minutes pays for its new runs only.

A thinned file is a plain CSV: every field a decimal number as Python's float() and pandas.read_csv
read it (`pd.read_csv("episodes.csv.xz")` gives its numbers), rows, columns and their order as the
trainer wrote them, its numbers in shorter forms:
- float32 columns, lossless: a column whose every value is exactly a float32 number (updates.csv's
  aBAR_rollout, scale, action_std and losses: float32 quantities that the trainer writes as the 17 digits
  of their float64 repr) is written in the shortest decimal that gives back that float32 (0.4797161817550659
  -> 0.47971618; a value whose short form does not keeps its text), its name quoted in the header
  (`"scale"`, which every CSV reader takes as `scale`), which tells plots.data to read the column as
  float32, bit for bit. Another reader gets the decimal, within float32's precision of the value (a
  relative 6e-8), and the exact value by casting it to float32 (`.astype("float32")`).
- episodes.csv's return and aBAR, lossy: DIGITS significant digits, written as the shortest decimal of
  the rounded value (repr(float(f"{x:.7g}")): 4123.457, 0.04616667, an exponent only where Python's repr
  writes one, below 1e-4), an error of at most 5e-7 of the value (HalfCheetah's return of 4000: +-0.002;
  Table 1 prints 4 digits).
- every other column (global_step, length, SPS, learning_rate) stays as the trainer wrote it.
Every thinned file is read back before it is written, by plots.data's reader: the lossless columns give
the same float64 values bit for bit (NaN as NaN), the lossy ones within their rounding; a file that would
not, or that plots.data reads only in part (a malformed row), is compressed as it is, with a warning.

What a table or figure can change: the antialiasing of a pixel. Table 1 (plots.table1) and Fig. 6, 9
and 10 read only summary.json, whose final_return and final_abar the trainer computed from the exact
values, and which is committed as written. Fig. 5 reads updates.csv's aBAR_rollout and action_std:
float32 columns, read back bit for bit.
Fig. 7 and 8 draw per-bin means of episodes.csv's return (Fig. 8 also its aBAR) over exact steps: the
rounding moves a mean by less than 5e-7 of its value, a thousandth of a pixel, which changes only a pixel
whose edge a curve crosses within that, by a level of its antialiasing (tests/test_archive.py: on the 20
committed HalfCheetah runs every table and Fig. 5 come out byte-identical).
--plain writes a file back in the trainer's form (every value as Python writes its float): the lossless
columns come back to the byte as the trainer wrote them; the lossy ones can only give their rounded values.
"""

from __future__ import annotations

import argparse
import csv
import io
import lzma
import os
import re
import sys
from pathlib import Path

import numpy as np

from plots.data import TwoForms, as_float32, csv_path, open_csv, read_table
from tgppo.runlog import EPISODES_FILE, SUMMARY_FILE, UPDATES_FILE, BadSummary, read_summary

FINISHED = ("complete", "diverged")
CSVS = (EPISODES_FILE, UPDATES_FILE)
DIGITS = 7  # significant digits of an episode's return and aBAR (the lossy columns)
LOSSY = {("episodes.csv", "return"): DIGITS, ("episodes.csv", "aBAR"): DIGITS}
XZ_PRESET = 9 | lzma.PRESET_EXTREME  # `xz -9e`
INTEGER = re.compile(r"-?\d+")
MARKABLE = re.compile(r'[^",\r\n]+')  # a header name that the csv module writes unquoted


class NotThinned(ValueError):
    """A CSV that thinning leaves as it is (a field that is not a number, a ragged row), or a thinned
    form that would not read back as its values (a bug): the message names the file and why."""


def finished(run_dir: Path) -> bool:
    try:
        return read_summary(run_dir).get("status") in FINISHED
    except BadSummary:
        return False


# --------------------------------------------------------------------------- thinning


def read_columns(text: str) -> tuple[list[str], list[list[str]], list[np.ndarray]]:
    """(names, each column's texts, each column's values as plots.data reads them) of a CSV's text;
    NotThinned for a file plots.data would read only in part."""
    names, values, bad = read_table(io.StringIO(text, newline=""))
    if not names:
        raise NotThinned("no header")
    if bad:
        raise NotThinned(f"{len(bad)} malformed row(s): {', '.join(bad[:3])}")
    rows = list(csv.reader(io.StringIO(text, newline="")))[1:]
    texts = [list(column) for column in zip(*rows)] if rows else [[] for _ in names]
    return names, texts, [values.get(n, np.empty(0)) for n in names]


def eol_of(text: str) -> str:
    return "\r\n" if text.partition("\n")[0].endswith("\r") else "\n"  # the trainer's csv module: \r\n


def is_float32(values: np.ndarray) -> bool:
    finite = values[np.isfinite(values)]
    return bool(np.all(finite.astype(np.float32).astype(np.float64) == finite))


def float32_texts(texts: list[str], values: np.ndarray) -> list[str]:
    """Each value's shortest float32 decimal where it is shorter than its text and reads back as it."""
    out = []
    for text, value in zip(texts, values):
        short = str(np.float32(value))
        back = as_float32(np.array([float(short)]))[0]
        out.append(short if len(short) < len(text) and back == value else text)
    return out


def rounded(value: float, digits: int = DIGITS) -> float:
    """value to `digits` significant digits (itself if not finite)."""
    return float(f"{value:.{digits}g}") if np.isfinite(value) else value


def rounded_texts(texts: list[str], values: np.ndarray, digits: int) -> list[str]:
    """Each finite value's rounding as its shortest decimal (Python's repr); the others as they are."""
    return [repr(rounded(v, digits)) if np.isfinite(v) else t for t, v in zip(texts, values)]


def thin_text(name: str, text: str) -> str:
    """A CSV's text thinned (the module's rules; `name`: episodes.csv or updates.csv); NotThinned if it
    cannot be."""
    names, texts, values = read_columns(text)
    eol = eol_of(text)
    thinned, float32 = [], []
    markable = all(MARKABLE.fullmatch(k) for k in names)  # else csv_header could not tell a quoted name
    for key, old, v in zip(names, texts, values):
        new = old
        if (name, key) in LOSSY:
            new = rounded_texts(old, v, LOSSY[name, key])
        elif markable and not all(INTEGER.fullmatch(t) for t in old) and is_float32(v):
            new = float32_texts(old, v)
            if any(float(t) != x and not np.isnan(x) for t, x in zip(new, v)):
                float32.append(key)  # some short form needs reading as float32
            else:
                new = old  # none does: the column keeps its texts and its name
        thinned.append(new)
    out = io.StringIO(newline="")
    writer = csv.writer(out, lineterminator=eol)
    if markable:  # the csv module quotes none of the names: a quoted one is a float32 column
        out.write(",".join(f'"{k}"' if k in float32 else k for k in names) + eol)
    else:
        writer.writerow(names)
    writer.writerows(zip(*thinned))
    result = out.getvalue()
    check_thinned(name, names, values, result)
    return result


def check_thinned(name: str, names: list[str], values: list[np.ndarray], thinned: str) -> None:
    """NotThinned unless the thinned text reads back as the values: bit for bit (NaN as NaN), the lossy
    columns within their rounding."""
    new_names, _, new_values = read_columns(thinned)
    if new_names != names:
        raise NotThinned(f"the header reads back as {new_names}, not {names}")
    for key, old, new in zip(names, values, new_values):
        same = (old == new) | (np.isnan(old) & np.isnan(new))
        if (name, key) in LOSSY:  # and the decimal's parse, within 1e-9 of the rounding
            same |= np.abs(old - new) <= 0.5 * 10.0 ** (1 - LOSSY[name, key]) * np.abs(old) * (1 + 1e-9)
        if not np.all(same):
            raise NotThinned(f"column {key} would read back other than it was written")


def plain_text(text: str) -> str:
    """A CSV, thinned or not, in the trainer's own form (every value as Python writes its float, integer
    columns as integers): a thinned file's lossless columns come back to the byte as the trainer wrote
    them, its lossy ones as their rounded values."""
    names, texts, values = read_columns(text)
    integer = [all(INTEGER.fullmatch(t) for t in column if t) for column in texts]
    out = io.StringIO(newline="")
    writer = csv.writer(out)  # the trainer's csv.DictWriter: \r\n
    writer.writerow(names)
    for row in zip(*values):
        writer.writerow([int(x) if i else float(x) for x, i in zip(row, integer)])
    return out.getvalue()


# --------------------------------------------------------------------------- files


def xz_bytes(text: str) -> bytes:
    """The text compressed as `xz -9e` does: an xz file holds no name or time, the same bytes on a rerun."""
    return lzma.compress(text.encode(), format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC64, preset=XZ_PRESET)


def write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def archive(run_dir: Path, log=print) -> tuple[list[Path], list[Path]]:
    """Thin a finished run's CSVs (plain or .gz) into .csv.xz in place, deleting the old files; (its files
    to commit, the .csv.gz it deleted). A CSV that cannot be thinned (NotThinned, said in `log`) is
    compressed as it is; TwoForms (from plots.data.csv_path) for a CSV in two forms, before any change."""
    sources = {name: csv_path(run_dir / name) for name in CSVS}
    deleted = []
    for name, source in sources.items():
        if not source.exists() or source.suffix == ".xz":  # .xz: archived already, thinned to itself
            continue
        with open_csv(source) as f:
            text = f.read()
        try:
            thin = thin_text(name, text)
        except NotThinned as e:
            log(f"warning: {source}: not thinned: {e}")
            thin = text
        write_atomic(run_dir / f"{name}.xz", xz_bytes(thin))
        source.unlink()
        if source.suffix == ".gz":
            deleted.append(source)
    files = [run_dir / SUMMARY_FILE, *(run_dir / f"{n}.xz" for n in CSVS if (run_dir / f"{n}.xz").exists())]
    return files, deleted


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("path", type=Path, help="a sweep's --logdir (with --plain: a CSV file)")
    parser.add_argument(
        "--plain", action="store_true", help="print the CSV PATH in the trainer's form (lossy: rounded)"
    )
    args = parser.parse_args(argv)
    if args.plain:
        return print_plain(args.path)
    if not args.path.is_dir():
        sys.exit(f"error: {args.path} is not a directory: give a sweep's --logdir")
    runs = sorted(p for p in args.path.iterdir() if p.is_dir() and finished(p))
    try:
        for run_dir in runs:  # every run checked before any is changed
            for name in CSVS:
                csv_path(run_dir / name)
    except TwoForms as e:
        sys.exit(f"error: {e}")
    for run_dir in runs:
        files, deleted = archive(run_dir, note)
        for path in files + deleted:
            print(path)
    return 0


def note(line: str) -> None:
    print(line, file=sys.stderr)  # stdout lists only the files to commit


def print_plain(path: Path) -> int:
    try:
        with open_csv(path) as f:
            text = f.read()
        sys.stdout.write(plain_text(text))
    except (OSError, lzma.LZMAError, NotThinned) as e:
        sys.exit(f"error: {path}: {e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
