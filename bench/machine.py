"""A one-line description of the machine a benchmark ran on."""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
from pathlib import Path


def describe_machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def report_header(title: str, module: str, argv: list[str] | None) -> list[str]:
    """The first lines of every benchmark report: title, date, machine, and the command that
    made it (``python -m MODULE`` with the arguments given)."""
    cmd = " ".join([f"python -m {module}", *(argv if argv is not None else sys.argv[1:])])
    return [
        f"# {title}",
        "",
        f"- date: {dt.date.today().isoformat()}",
        f"- machine: {describe_machine()}",
        f"- command: `{cmd}`",
    ]


def add_out_argument(ap: argparse.ArgumentParser, name: str) -> None:
    """``--out``: the report's markdown file (its JSON, where a script writes one, beside it), or
    a directory to write ``name`` into. Resolved when the arguments are parsed: a directory
    given as the file made search_quality fail after its runs, and lose them."""
    default = Path("bench/results") / name

    def path(arg: str) -> Path:
        p = Path(arg)
        return p / name if p.is_dir() or arg.endswith("/") else p

    ap.add_argument(
        "--out", type=path, default=default, help=f"the report, or a directory for {name} (default {default})"
    )


def write_report(out: Path, lines: list[str]) -> None:
    """Write a benchmark's markdown report and print it (every bench script ends this way)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
