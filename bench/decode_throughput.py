"""Decode throughput: the grammar's stream decoder (spec/stream.py), its generated decoders
(spec/compiled.py) and its numpy path (spec/bulk.py) against a plain-Python framing loop, over
the same bytes; in this process, and as whole processes a user runs.

    python bench/decode_throughput.py [--frames 1000000] [--repeat 3] [--rounds 5] [--no-process]
                                      [--quick]

--quick (or TETRA_BENCH_QUICK=1): 2,000 frames, one run of each, small inputs: it shows the
bench runs and prints every figure line, in seconds; its figures mean nothing.

IN-PROCESS (imports done, grammar built; each line the best of --repeat runs, spread printed;
the rows run in turn in each round, so a burst of load falls on all alike).
Two streams of request frames:
- distinct: BE/BH with random speeds (every frame differs), the rest polls; the honest figure,
  what traffic whose frames change every poll gets. Decoded with no cache.
- pooled: frames drawn from ~560 frames, as before; decoded through the grammar's decode cache
  (repeated frames are judged once). Printed beside the honest figure, never instead of it.

WHOLE PROCESS (bench/whole_process.py: sides interleaved over --rounds rounds, median ratio,
load average printed): `tetra-conform decode --stream FILE --board drive --summary` against
`python bench/plain_loop.py FILE` on issue 25's file (bench/inputs.py: 1 M distinct drive
frames, 60 % BE and 10 % BH with random speeds, the rest polls). No cache: every frame differs.

Aims: distinct, no cache, >= 0.5x the plain loop in-process (issue 16); the command as a whole
process >= 0.6x the plain loop's process (issue 25).
"""
from __future__ import annotations

import argparse
import random
import time

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from plain_loop import reference_loop  # noqa: E402

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar  # noqa: E402

POLLS = ("AA", "CG", "PN", "PI", "PD", "AC1", "AC0")


def make_stream(n: int, seed: int = 1, distinct: bool = True) -> tuple[bytes, int]:
    g = serial_grammar()
    rnd = random.Random(seed)
    if distinct:
        speeds = lambda: [rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)]  # noqa: E731
        frames = [g.encode_request(rnd.choice(("BE", "BH")), speeds()) if rnd.random() < 0.6
                  else g.encode_request(rnd.choice(POLLS)) for _ in range(n)]
        return b"".join(frames), n
    pool = [g.encode_request("BE", [rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)]) for _ in range(500)]
    pool += [g.encode_request(c) for c in POLLS]
    pool += [g.encode_request("PE", [rnd.randint(0, 63)]) for _ in range(50)]
    pool += [g.encode_request("LD", [50, 5, 100, 3, 20]), g.encode_request("BD", [0, 0, 10000]),
             g.encode_request("XB", [5, 438]), g.encode_request("Pe", [2, 1])]
    frames = [rnd.choice(pool) for _ in range(n)]
    return b"".join(frames), n


def grammar_decoder(data: bytes, chunk: int = 4096, cached: bool = False) -> int:
    """StreamDecoder cuts frames, the grammar's generated decoders judge each (LRC, fields,
    ranges). `cached`: through SerialGrammar.decode's cache of repeated frames."""
    g = serial_grammar()
    dec = StreamDecoder("request")
    decode = g.decode if cached else g.decode_uncached
    count = 0
    for i in range(0, len(data), chunk):
        for ev in dec.feed(data[i:i + chunk]):
            if ev.__class__ is not FramingError and not decode(ev.raw).errors:
                count += 1
    return count


def interpreted_decoder(data: bytes, chunk: int = 4096) -> int:
    """The same with the interpretive decoder (what every frame cost before spec/compiled.py)."""
    g = serial_grammar()
    dec = StreamDecoder("request")
    count = 0
    for i in range(0, len(data), chunk):
        for ev in dec.feed(data[i:i + chunk]):
            if ev.__class__ is not FramingError and not g._decode(ev.raw).errors:
                count += 1
    return count


def bulk_summary(data: bytes, chunk: int = 1 << 16, board=None) -> int:
    """What `decode --stream --summary` does: runs of clean requests judged at once with numpy
    (spec/bulk.py), the rest through the stream decoder and the grammar."""
    from tetra_conformance.spec.bulk import CleanRun, RequestRuns
    g = serial_grammar()
    runs = RequestRuns(g, board, StreamDecoder("any"))
    count = 0
    pieces = [data[i:i + chunk] for i in range(0, len(data), chunk)]
    for events in [runs.feed(p) for p in pieces] + [runs.finish()]:
        for ev in events:
            if ev.__class__ is CleanRun:
                count += ev.frames
            elif ev.__class__ is not FramingError and not g.decode_uncached(ev.raw, board).errors:
                count += 1
    return count


def interleaved(rows, data, repeat):
    """Each row timed once per round, the rows in turn (the machine is shared: a burst of load
    falls on all of them alike) -> [(best s, worst s, result)] in the rows' order."""
    runs = [[] for _ in rows]
    got = [None] * len(rows)
    for _ in range(repeat):
        for i, (_, fn) in enumerate(rows):
            serial_grammar().decode.cache_clear()
            t0 = time.perf_counter()
            got[i] = fn(data)
            runs[i].append(time.perf_counter() - t0)
    return [(min(r), max(r), g) for r, g in zip(runs, got)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=5, help="whole-process rounds")
    ap.add_argument("--no-process", action="store_true", help="skip the whole-process figures")
    ap.add_argument("--inputs", default=None, help="folder of bench/inputs.py's files")
    ap.add_argument("--quick", action="store_true", help="tiny inputs, one run: the figure lines only")
    args = ap.parse_args()
    import inputs
    if inputs.quick_mode(args.quick):
        args.quick, args.frames, args.repeat, args.rounds = True, inputs.QUICK["frames"], 1, 1
        print("QUICK MODE: tiny inputs, one run each; the figures below mean nothing")
    print(f"IN-PROCESS (this process; {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f} at the start)")
    ratios = {}
    for label, distinct in (("distinct", True), ("pooled", False)):
        data, n = make_stream(args.frames, distinct=distinct)
        mb = len(data) / 1e6
        print(f"{label} stream: {n:,} frames, {mb:.1f} MB ({len(data) / n:.1f} B/frame)")
        rows = [("reference loop", reference_loop),
                ("grammar, generated, no cache", grammar_decoder),
                ("numpy runs (decode --summary), no cache", bulk_summary),
                ("grammar, generated, cached", lambda d: grammar_decoder(d, cached=True))]
        if distinct:
            rows.append(("grammar, interpreted, no cache", interpreted_decoder))
        best = {}
        for (name, _), (lo, hi, got) in zip(rows, interleaved(rows, data, args.repeat)):
            best[name] = n / lo
            print(f"  {name:32} {n / lo / 1e3:7.0f} k frames/s  {mb / lo:6.1f} MB/s  "
                  f"(spread {n / hi / 1e3:.0f}-{n / lo / 1e3:.0f} k/s; {got:,} valid)")
        ref = best["reference loop"]
        for name in best:
            if name != "reference loop":
                ratios[f"{label}: {name}"] = best[name] / ref
        ratios[f"{label}: cache"] = best["grammar, generated, cached"] / best["grammar, generated, no cache"]
    load = os.getloadavg()[0]
    for name, r in ratios.items():
        if name.endswith(": cache"):
            continue
        note = ""
        if name == "distinct: grammar, generated, no cache":
            note = f"  <- the honest figure (aim >= 0.5: {'met' if r >= 0.5 else 'NOT met'})"
        elif "cached" in name:
            c = ratios[name.split(":")[0] + ": cache"]
            verdict = "helped" if c > 1.1 else "hurt" if c < 0.9 else "made no difference"
            note = f"  (the decode cache {verdict}: {c:.2f}x the same decoder without it)"
        print(f"IN-PROCESS ratio {name:48} {r:.2f}x the plain loop{note} (load {load:.1f})")
    if not args.no_process:
        whole_process(args)


def whole_process(args):
    import inputs
    from whole_process import compare, report, script, tetra

    made = inputs.quick() if args.quick else inputs.make(args.inputs or inputs.DEFAULT_DIR, log=print)
    path = made["decode"]
    n = inputs.QUICK["frames"] if args.quick else 1_000_000
    print(f"WHOLE PROCESS ({os.cpu_count()} cores; {n:,} distinct drive frames, "
          f"{os.path.getsize(path) / 1e6:.1f} MB, {path}; no cache)")
    res = compare({"plain loop": script("plain_loop.py", path),
                   "decode --stream --summary": tetra("decode", "--stream", path, "--board", "drive",
                                                      "--summary")}, args.rounds,
                  warmup=not args.quick)
    med = report(res, "plain loop", "decode --stream --summary",
                 "decode --stream --summary / the plain loop process (frames per second)", aim=0.6)
    walls = res["wall"]["decode --stream --summary"]
    print(f"    decode --stream --summary: {n / min(walls) / 1e3:.0f} k frames/s at best, "
          f"{n / sorted(walls)[len(walls) // 2] / 1e3:.0f} k/s median; ratio {med:.2f}x")


if __name__ == "__main__":
    main()
