"""Commands timed as a user runs them: whole processes, start-up and imports included.

The machine is shared: each comparison runs its sides in turn (A, B, A, B ... over --rounds
rounds, the order flipped every other round) so a burst of someone else's load falls on both,
and reports each round's ratio, their median, the wall and CPU seconds of each side and the
load average before and after. One warm-up run of each side is not timed: it writes the
bytecode (as `pip install` leaves it; this environment may set PYTHONDONTWRITEBYTECODE) and
brings the input files into the page cache, for both sides alike.
"""
from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
PYTHON = sys.executable


def tetra(*args) -> list[str]:
    """The command line a user types: `tetra-conform ARGS` (the console script of this venv)."""
    script = os.path.join(os.path.dirname(PYTHON), "tetra-conform")
    return [script, *map(str, args)] if os.path.exists(script) else \
        [PYTHON, "-m", "tetra_conformance", *map(str, args)]


def script(name, *args) -> list[str]:
    """One of the plain yardsticks beside this file, run as its own process."""
    return [PYTHON, os.path.join(HERE, name), *map(str, args)]


def _env():
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def run(argv) -> tuple[float, float, int]:
    """-> (wall s, CPU s of the process and the children it waited for, exit code)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=_env())
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    err = p.stderr.read().decode(errors="replace")
    p.stderr.close()
    p.returncode = os.waitstatus_to_exitcode(status)
    if p.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(argv)} exited {p.returncode}: {err[-500:]}")
    return wall, usage.ru_utime + usage.ru_stime, p.returncode


def compare(sides: dict, rounds: int, progress=print, warmup: bool = True) -> dict:
    """sides: name -> argv. -> {"wall": {name: [s]}, "cpu": {...}, "load": [(before, after)]}.
    warmup=False (the quick mode) skips the untimed first run of each side."""
    names = list(sides)
    for name in names if warmup else ():
        run(sides[name])     # warm-up: bytecode written, inputs cached; not timed
    out = {"wall": {n: [] for n in names}, "cpu": {n: [] for n in names}, "load": []}
    for r in range(rounds):
        before = os.getloadavg()[0]
        for name in (names if r % 2 == 0 else names[::-1]):
            wall, cpu, _ = run(sides[name])
            out["wall"][name].append(wall)
            out["cpu"][name].append(cpu)
        out["load"].append((before, os.getloadavg()[0]))
        progress(f"    round {r + 1}/{rounds}: " + ", ".join(
            f"{n} {out['wall'][n][-1]:.2f} s" for n in names) + f" (load {before:.1f})")
    return out


def ratio(result, slow, fast, what="wall") -> tuple[float, list[float]]:
    """Median over the rounds of time(slow) / time(fast): how many times faster `fast` is."""
    rounds = [a / b for a, b in zip(result[what][slow], result[what][fast])]
    return statistics.median(rounds), rounds


def describe(result) -> str:
    loads = [x for pair in result["load"] for x in pair]
    return (f"load average {min(loads):.1f}-{max(loads):.1f} during the rounds, "
            f"{os.cpu_count()} cores")


def report(result, slow, fast, label, aim=None, what_is_faster="") -> float:
    """Print one whole-process ratio (wall, with CPU beside it) and return the wall median."""
    med, rounds = ratio(result, slow, fast)
    cpu_med, _ = ratio(result, slow, fast, "cpu")
    verdict = "" if aim is None else f"  (aim >= {aim}: {'met' if med >= aim else 'NOT met'})"
    print(f"  WHOLE PROCESS {label}: {med:.2f}x{verdict}")
    print(f"    rounds (wall {slow} / {fast}): {', '.join(f'{x:.2f}' for x in rounds)}; "
          f"median of CPU seconds {cpu_med:.2f}x; {describe(result)}")
    for name in (slow, fast):
        walls, cpus = result["wall"][name], result["cpu"][name]
        print(f"    {name}: wall median {statistics.median(walls):.2f} s "
              f"(min {min(walls):.2f}), CPU median {statistics.median(cpus):.2f} s")
    return med
