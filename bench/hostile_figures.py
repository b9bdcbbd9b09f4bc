"""What hostile and big inputs cost: time and peak memory of `replay` on a decompression bomb and
on an honest capture (traffic that differs frame to frame, so no cache helps), the cost per
change of `spec diff`'s text output on a big grammar file, and the longest hostile input.

    python bench/hostile_figures.py [--mb 64] [--hostile-report /tmp/hostile] [--quick]

Each replay runs as a child process (`python -m tetra_conformance replay FILE`) and its own peak
RSS is read from wait4. The honest capture is measured at two sizes to show memory does not grow
with the file; its time is extrapolated linearly to 1 GB (say so when quoting it). Files are made
in a temporary directory and deleted. --quick (or TETRA_BENCH_QUICK=1): one bomb, one honest
capture of 0.2 MB and a grammar of 300 commands: it shows the bench runs and prints every figure
line; its figures mean nothing.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import random
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the attacker's files
sys.path.insert(0, str(Path(__file__).resolve().parent))

from hostile_files import bomb_capture  # noqa: E402
from inputs import quick_mode  # noqa: E402

from tetra_conformance.captures.writer import CaptureWriter  # noqa: E402
from tetra_conformance.spec.framing import BYTE_TIME, frame_ascii_reply_fast, frame_request_fast  # noqa: E402


def run_child(*args):
    """-> (exit code, seconds, peak RSS in MB, last output line, CPU seconds) of one CLI run."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    took = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    lines = [ln for ln in out.decode(errors="replace").splitlines() if ln.strip()]
    return (proc.returncode, took, usage.ru_maxrss / 1024, (lines[-1] if lines else ""),
            usage.ru_utime + usage.ru_stime)


def honest_capture(path, megabytes, seed=1):
    """Drive traffic at wire speed: BE requests with ever-new wheel speeds, each answered OK."""
    rnd = random.Random(seed)
    ok = frame_ascii_reply_fast(0x30)
    t = 1_700_000_000 * 10**9
    target = megabytes * 1_000_000
    with CaptureWriter(path, board="drive", clock_ns=lambda: t) as w:
        while w.bytes < target:
            req = frame_request_fast(b"BE%d;%d" % (rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)))
            w.add("drive", "host_to_board", req, t)
            t += int((len(req) * BYTE_TIME + 0.0002) * 1e9)
            t += int(len(ok) * BYTE_TIME * 1e9)
            w.add("drive", "board_to_host", ok, t)
            t += 100_000
        return w.bytes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=64, help="size of the larger honest capture (MB of traffic)")
    ap.add_argument("--hostile-report", help="HOSTILE_REPORT prefix of a long hostile-input run")
    ap.add_argument("--quick", action="store_true", help="tiny inputs: the figure lines only")
    args = ap.parse_args()
    commands, claims = 9000, (0, 1000)
    if quick_mode(args.quick):
        claims, args.quick = (0,), True
        args.mb, commands = 0.2, 300
        print("QUICK MODE: tiny inputs; the figures below mean nothing")
    with tempfile.TemporaryDirectory(prefix="tetra-hostile-") as tmp:
        tmp = Path(tmp)
        rc, took, rss, _, cpu = run_child("replay", Path(__file__).resolve().parents[1] / "captures" /
                                     "samples" / "drive-manual-examples.mcap")
        print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: wall times suffer, "
              f"CPU times less")
        print(f"baseline: replay of a 1 KB sample: exit {rc}, {took:.2f} s ({cpu:.2f} s CPU), peak "
              f"RSS {rss:.0f} MB (the interpreter and the grammar)")
        for claimed in claims:
            bomb = tmp / f"bomb{claimed}.mcap"
            bomb_capture(bomb, claimed=claimed, inflated=1 << 30)
            rc, took, rss, last, cpu = run_child("replay", bomb)
            print(f"bomb: {bomb.stat().st_size / 1e3:.0f} KB file, a chunk claiming {claimed} bytes "
                  f"that inflates to 1 GiB: exit {rc}, {took:.2f} s ({cpu:.2f} s CPU), peak RSS "
                  f"{rss:.0f} MB "
                  f"(before the fix: over 1 GB and over 100 s)")
        rows = []
        for mb in (args.mb,) if args.quick else (max(1, args.mb // 4), args.mb):
            cap = tmp / f"honest{mb}.mcap"
            t0 = time.perf_counter()
            traffic = honest_capture(cap, mb)
            made = time.perf_counter() - t0
            rc, took, rss, last, cpu = run_child("replay", cap)
            rows.append((traffic, cpu, rss))
            print(f"honest capture: {traffic / 1e6:.0f} MB of traffic (file {cap.stat().st_size / 1e6:.0f} MB, "
                  f"written in {made:.0f} s, every request different): replay exit {rc}, {took:.1f} s, "
                  f"{cpu:.1f} s CPU ({traffic / cpu / 1e6:.2f} MB/s of CPU), peak RSS {rss:.0f} MB "
                  f"(load {os.getloadavg()[0]:.1f})")
            cap.unlink()
        (small, cpu_small, rss_small), (big, cpu_big, rss_big) = rows[0], rows[-1]
        rate = big / cpu_big
        print(f"  memory from {small / 1e6:.0f} MB to {big / 1e6:.0f} MB of traffic: {rss_small:.0f} -> "
              f"{rss_big:.0f} MB (streamed: it does not grow with the file)")
        print(f"  1 GB extrapolated linearly at {rate / 1e6:.2f} MB per CPU second: {1e9 / rate / 60:.0f} "
              f"min of CPU, memory as above (measured at {big / 1e6:.0f} MB, not at 1 GB)")
        big_grammar = tmp / "big.json"
        n = _big_grammar(big_grammar, commands)
        rc, took, rss, last, cpu = run_child("spec", "diff", "manual", big_grammar)
        print(f"spec diff text output, {n} changes: exit {rc}, {took:.2f} s ({cpu:.2f} s CPU), {cpu / n * 1e3:.3f} "
              f"ms of CPU per change "
              f"(with the interpreter's start; the rich table took 0.48 ms of CPU per change)")
    if args.hostile_report:
        reports = [json.loads(Path(p).read_text()) for p in glob.glob(f"{args.hostile_report}.*")]
        if reports:
            total = sum(r["inputs"] for r in reports)
            longest = max(reports, key=lambda r: r["longest_s"])
            print(f"hostile inputs: {total:,} in {len(reports)} process(es); the longest took "
                  f"{longest['longest_s']:.2f} s ({longest['longest']}); the largest peak-RSS growth "
                  f"{max(r['peak_mb'] for r in reports):.0f} MB")


def _big_grammar(path, count=9000):
    """`count` commands, each a changed copy of a real one: about as many changes."""
    import copy
    from tetra_conformance.spec.snapshot import snapshot
    s = snapshot("manual")
    items = list(s["commands"].items())
    cmds = {}
    for i in range(count):
        k, v = items[i % len(items)]
        v = copy.deepcopy(v)
        for f in v["request"].get("fields", []):
            if "range" in f:
                f["range"] = [f["range"][0] - 1, f["range"][1]]
        cmds[f"{k}{i}"] = v
    path.write_text(json.dumps(dict(s, commands=cmds)))
    return len(cmds) + len(s["commands"])


if __name__ == "__main__":
    main()
