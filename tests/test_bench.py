"""The benchmarks' shared command line: where a report goes."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.machine import add_out_argument


def _out(args: list[str]) -> Path:
    ap = argparse.ArgumentParser()
    add_out_argument(ap, "search_quality.md")
    return ap.parse_args(args).out


def test_out_is_a_file_or_a_directory_for_the_report(tmp_path: Path) -> None:
    assert _out([]) == Path("bench/results/search_quality.md")
    assert _out(["--out", str(tmp_path / "sq.md")]) == tmp_path / "sq.md"
    # An existing directory, or a path ending in a slash, gets the report inside it: given as
    # the file, a directory failed the write after every run was done.
    assert _out(["--out", str(tmp_path)]) == tmp_path / "search_quality.md"
    assert _out(["--out", f"{tmp_path}/new/"]) == tmp_path / "new" / "search_quality.md"
