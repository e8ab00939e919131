"""docs/BENCHMARKS.md is written by the benchmarks: each run replaces its own section and leaves the others."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from _record import write_section  # noqa: E402


def test_a_section_is_replaced_and_the_others_kept(tmp_path: Path):
    doc = tmp_path / "BENCHMARKS.md"
    write_section("bench_a.py", "python benchmarks/bench_a.py", "a: 1.0 ms\n", doc)
    write_section("bench_b.py", "python benchmarks/bench_b.py", "b: 2.0 ms\n", doc)
    write_section("bench_a.py", "python benchmarks/bench_a.py --points 10", "a: 0.5 ms\n", doc)
    text = doc.read_text()
    assert text.startswith("# Benchmarks")
    assert "a: 0.5 ms" in text and "a: 1.0 ms" not in text and "b: 2.0 ms" in text
    assert text.count("<!-- begin bench_a.py -->") == 1 and text.index("bench_a.py") < text.index("bench_b.py")
    assert "--points 10" in text


def test_a_benchmark_run_writes_its_output_and_no_doc_leaves_the_file_alone(tmp_path: Path):
    script = tmp_path / "bench_tiny.py"
    doc = tmp_path / "BENCHMARKS.md"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(REPO / 'benchmarks')!r})\n"
        "import _record\n"
        f"_record.DOC = __import__('pathlib').Path({str(doc)!r})\n"
        "with _record.recorded(__file__):\n"
        "    print('tiny: 3 x')\n")
    run = subprocess.run([sys.executable, str(script), "--no-doc"], capture_output=True, text=True, check=True)
    assert "tiny: 3 x" in run.stdout and not doc.exists()
    subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=True)
    assert "tiny: 3 x" in doc.read_text()
