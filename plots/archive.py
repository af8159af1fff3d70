"""Ready a logdir's finished runs for committing: gzip their CSVs, list their files.

    python -m plots.archive results/full/runs | xargs git add

A finished run is one whose summary.json says complete or diverged (a sweep keeps both: variants'
statuses); its episodes.csv and updates.csv become .csv.gz (`gzip -n`: the same bytes on every machine),
which the plots read as the plain files, so that the full grid stays a few tens of MB. Runs still training,
interrupted or failed are left as they are and not listed: only finished runs are committed.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import shutil
import sys
from pathlib import Path

FINISHED = ("complete", "diverged")
CSVS = ("episodes.csv", "updates.csv")


def finished(run_dir: Path) -> bool:
    try:
        with open(run_dir / "summary.json") as f:
            return json.load(f).get("status") in FINISHED
    except (OSError, ValueError, AttributeError):
        return False


def archive(run_dir: Path) -> list[Path]:
    """Gzip a finished run's CSVs in place (an existing .gz is kept); its files to commit."""
    for name in CSVS:
        plain, packed = run_dir / name, run_dir / f"{name}.gz"
        if plain.exists():
            tmp = packed.with_suffix(".gz.tmp")
            with (
                open(plain, "rb") as f,
                open(tmp, "wb") as raw,
                gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as g,
            ):
                shutil.copyfileobj(f, g)
            os.replace(tmp, packed)
            plain.unlink()
    return [run_dir / "summary.json", *(run_dir / f"{n}.gz" for n in CSVS if (run_dir / f"{n}.gz").exists())]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("logdir", type=Path)
    logdir = parser.parse_args(argv).logdir
    if not logdir.is_dir():
        sys.exit(f"error: {logdir} is not a directory: give a sweep's --logdir")
    for run_dir in sorted(p for p in logdir.iterdir() if p.is_dir() and finished(p)):
        for path in archive(run_dir):
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
