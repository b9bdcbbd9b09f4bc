"""The README's figures name the bench that prints them, and those benches still run.

Every figure row of the README names its source as "`bench/NAME.py`: `LINE`", LINE being the
start of the line that bench prints with the figure. Each bench is run in its quick mode
(TETRA_BENCH_QUICK=1: tiny inputs, one run; its numbers mean nothing) as a whole process, and
each LINE must be in what it printed. So a bench renamed, broken or no longer printing a
figure the README quotes fails here, not in a reader's hands. No figure is judged: speed is
measured by the benches, never asserted in a test.

The default suite runs the two cheapest (decode and replay: about 4 s of CPU together);
TETRA_BENCH_LONG=1 runs hostile_figures.py and scale.py too (about 5 s of CPU each), and
clientcheck_corpus.py (three hosts under clientcheck, about 7 s). scale.py's
quick mode leaves out the fuzz campaign (its shrinking alone takes ~50 s): its LINE is looked
for in scale.py's source instead, unless TETRA_BENCH_LONG=1 runs it too (20 cases).
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCE = re.compile(r"`(bench/\w+\.py)`: `([^`]+)`")
BENCHES = ("decode_throughput.py", "replay_throughput.py", "hostile_figures.py", "scale.py",
           "clientcheck_corpus.py")
LONG = os.environ.get("TETRA_BENCH_LONG", "") not in ("", "0")


def readme_sources() -> dict[str, list[str]]:
    """bench file name -> the lines the README quotes from it."""
    out: dict[str, list[str]] = {}
    for bench, line in SOURCE.findall((ROOT / "README.md").read_text(encoding="utf-8")):
        out.setdefault(Path(bench).name, []).append(line)
    return out


def test_every_figure_row_names_a_bench_that_exists():
    sources = readme_sources()
    assert set(BENCHES) <= set(sources), f"benches no README figure quotes: {set(BENCHES) - set(sources)}"
    for name in sources:
        assert (ROOT / "bench" / name).exists(), f"README quotes bench/{name}, which is not there"


@pytest.mark.parametrize("bench", [
    *BENCHES[:2],
    *(pytest.param(b, marks=pytest.mark.skipif(not LONG, reason="about 5 s of CPU: TETRA_BENCH_LONG=1"))
      for b in BENCHES[2:])])
def test_bench_quick_mode_prints_the_readme_figure_lines(bench):
    quoted = readme_sources().get(bench, [])
    extra = ["--fuzz-cases", "20"] if bench == "scale.py" and LONG else []
    env = dict(os.environ, TETRA_BENCH_QUICK="1")
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / bench), *extra], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{bench} --quick exited {proc.returncode}:\n{proc.stderr[-2000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.stdout.startswith("QUICK MODE"), proc.stdout[:200]
    source = (ROOT / "bench" / bench).read_text(encoding="utf-8")
    for line in quoted:
        if bench == "scale.py" and "fuzz" in line and not extra:
            assert line in source, f"README quotes {line!r}, which scale.py no longer prints"
            continue
        assert line in proc.stdout, f"README quotes {line!r}; {bench} --quick printed:\n{proc.stdout}"
