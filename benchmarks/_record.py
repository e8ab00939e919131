"""``docs/BENCHMARKS.md``, written by the benchmarks (``make bench``; this module is not a benchmark).

A benchmark run as a script prints its figures as before and, with :func:`recorded`, also writes that output
into its own section of ``docs/BENCHMARKS.md`` (replacing the section of its previous run), headed by the
command line, the date, the commit and the machine.  ``--no-doc`` (or ``WEEDSEG_BENCH_DOC=0``) leaves the
file alone: for runs with non-default sizes or on another machine that should not replace the record.
"""

from __future__ import annotations

import contextlib
import datetime
import io
import os
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Iterator, TextIO

__all__ = ["DOC", "recorded", "write_section"]

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"
_PREAMBLE = """# Benchmarks

Written by the benchmarks (`make bench`, or one of `benchmarks/bench_*.py`): each replaces its own section
with the output of its newest run. Figures are from the machine named in each section; speed figures are
ratios against a baseline measured in the same run, as the machine may be shared.
"""


class _Tee(io.TextIOBase):
    def __init__(self, *streams: TextIO) -> None:
        self.streams = streams

    def write(self, text: str) -> int:
        for stream in self.streams:
            stream.write(text)
        return len(text)

    def flush(self) -> None:
        for stream in self.streams:
            stream.flush()


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _machine() -> str:
    model = ""
    try:
        model = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("model name")), "")
    except OSError:
        pass
    return f"{os.cpu_count()} cores{f' ({model})' if model else ''}, Python {platform.python_version()}"


def write_section(name: str, command: str, output: str, doc: Path) -> None:
    """Replace (or append) section ``name`` of ``doc`` with ``output`` of ``command``."""
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    body = (f"{begin}\n## {name}\n`{command}` — {stamp}, commit {_commit()}, {_machine()}\n\n```\n"
            f"{output.rstrip()}\n```\n{end}")
    text = doc.read_text() if doc.exists() else _PREAMBLE
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.DOTALL)
    text = pattern.sub(lambda _: body, text) if pattern.search(text) else text.rstrip() + "\n\n" + body + "\n"
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text)


@contextlib.contextmanager
def recorded(script: str) -> Iterator[None]:
    """Run a benchmark's ``main()`` inside: its standard output also goes to its section of :data:`DOC`
    (written only if the block ends without an error or a non-zero exit, and unless ``--no-doc``)."""
    keep = "--no-doc" not in sys.argv and os.environ.get("WEEDSEG_BENCH_DOC", "1") != "0"
    if "--no-doc" in sys.argv:
        sys.argv.remove("--no-doc")
    name = Path(script).name
    command = " ".join(["python", f"benchmarks/{name}", *sys.argv[1:]])
    buffer = io.StringIO()
    ok = False
    try:
        with contextlib.redirect_stdout(_Tee(sys.stdout, buffer)):
            yield
        ok = True
    except SystemExit as exit_:
        ok = exit_.code in (None, 0)
        raise
    finally:
        if keep and ok:
            write_section(name, command, buffer.getvalue(), DOC)
