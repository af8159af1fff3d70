"""The committed reduced reproduction (results/) is what the scripts make from its runs."""

from pathlib import Path

import pytest

from plots import table1

RESULTS = Path(__file__).resolve().parent.parent / "results"


@pytest.mark.skipif(not (RESULTS / "runs").is_dir(), reason="no committed results")
def test_committed_table_matches_what_the_script_makes(tmp_path):
    table1.main([str(RESULTS / "runs"), "--out", str(tmp_path)])
    for name in ("table1.md", "table1.csv"):
        assert (tmp_path / name).read_text() == (RESULTS / name).read_text(), name
