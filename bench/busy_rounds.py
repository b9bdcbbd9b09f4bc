"""Issue 27's rounds: the commands a user runs against the reference, with CPU-bound processes
beside them, round after round; each command's exit code and verdict line, the load, and
whether the round held.

    python bench/busy_rounds.py [--rounds 3] [--load 2] [--shared-load]

A round holds when `check drive`, `check power` and `check tcp` pass (exit 0), `fuzz tcp
--target reference --cases 300` and `fuzz drive --cases 600` find nothing (exit 0), and the
seeded timing faults are still found (`late-answer` on the drive board, `accept-sleep` on the
TCP module: exit 1, by `check` and by `fuzz`). Every command runs as a user runs it (a whole
process, in a folder of its own: its results database and findings are there). `.ci/run` on a
fresh clone is the round's last part; it is not started here (it takes about 8 minutes under
that load): run it beside the same load (two `python3 -c 'while True: pass' tetra-burner`)."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "hosts"))

from corpus import cpu_load  # noqa: E402

# (what it is, the command's arguments, the exit code a correct harness gives)
COMMANDS = (
    ("check drive", ["check", "drive"], 0),
    ("check power", ["check", "power"], 0),
    ("check tcp", ["check", "tcp"], 0),
    ("fuzz tcp 300", ["fuzz", "tcp", "--target", "reference", "--cases", "300"], 0),
    ("fuzz drive 600", ["fuzz", "drive", "--cases", "600"], 0),
    ("check drive late-answer", ["check", "drive", "--fault", "late-answer"], 1),
    ("check tcp accept-sleep", ["check", "tcp", "--fault", "accept-sleep"], 1),
    ("fuzz drive late-answer", ["fuzz", "drive", "--fault", "late-answer", "--cases", "300"], 1),
    ("fuzz tcp accept-sleep", ["fuzz", "tcp", "--fault", "accept-sleep", "--cases", "300"], 1),
)


def tetra(args) -> list[str]:
    script = os.path.join(os.path.dirname(sys.executable), "tetra-conform")
    return [script, *args] if os.path.exists(script) else [sys.executable, "-m", "tetra_conformance", *args]


def verdict_lines(out: str) -> str:
    """What a reader looks at first: the summary lines, and what was judged again or not judged."""
    keep = [line.strip() for line in out.splitlines()
            if any(w in line for w in ("passed", "failed", "finding", "cases in", "not judged",
                                        "judged again", "not confirmed", "error:"))]
    return " | ".join(keep[-4:])[:400]


def run_round(n: int, workdir: str) -> bool:
    held = True
    for name, args, want in COMMANDS:
        before = os.getloadavg()[0]
        t0 = time.monotonic()
        try:
            p = subprocess.run(tetra(args), cwd=workdir, capture_output=True, text=True, timeout=1800)
        except subprocess.TimeoutExpired as exc:   # a command that never ends is a round that did not hold
            out = exc.stdout or ""
            out = out.decode(errors="replace") if isinstance(out, bytes) else out
            p = subprocess.CompletedProcess(exc.cmd, -1, out, "did not end within 1800 s")
        took = time.monotonic() - t0
        ok = p.returncode == want and "Traceback" not in p.stderr
        held &= ok
        print(f"  round {n} {name:<24} exit {p.returncode} (want {want}) {'ok ' if ok else 'BAD'} "
              f"{took:6.1f} s, load {before:.1f}-{os.getloadavg()[0]:.1f}: "
              f"{verdict_lines(p.stdout + p.stderr)}", flush=True)
    return held


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--load", type=int, default=2, help="CPU-bound processes beside the commands")
    ap.add_argument("--shared-load", action="store_true",
                    help="count CPU-bound processes already running (`tetra-burner` in their "
                         "command line) toward --load")
    args = ap.parse_args()
    print(f"{args.rounds} round(s), {args.load} CPU-bound process(es) beside, "
          f"{os.cpu_count()} cores", flush=True)
    results = []
    with cpu_load(args.load, shared=args.shared_load):
        for n in range(1, args.rounds + 1):
            with tempfile.TemporaryDirectory(prefix="tetra-busy-round-") as workdir:
                results.append(run_round(n, workdir))
            print(f"round {n}: {'held' if results[-1] else 'DID NOT HOLD'}", flush=True)
    in_a_row = 0
    for r in results:
        in_a_row = in_a_row + 1 if r else 0
    print(f"{sum(results)} of {len(results)} round(s) held; {in_a_row} in a row at the end")
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
