"""Decode throughput: the grammar's stream decoder (spec/stream.py) and its generated decoders
(spec/compiled.py) against a plain-Python framing loop, over the same bytes, in the same run.

    python bench/decode_throughput.py [--frames 1000000] [--repeat 3]

Two streams of request frames:
- distinct: BE/BH with random speeds (every frame differs), the rest polls; the honest figure,
  what traffic whose frames change every poll gets. Decoded with no cache.
- pooled: frames drawn from ~560 frames, as before; decoded through the grammar's decode cache
  (repeated frames are judged once). Printed beside the honest figure, never instead of it.

Aims (issue 16): distinct frames, no cache, >= 0.5x the plain loop. Each line is the best of
--repeat runs (the machine is shared); the spread is printed.
"""
from __future__ import annotations

import argparse
import random
import time

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar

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


def reference_loop(data: bytes) -> int:
    """Find ETX, XOR the LRC, split the fields: the plain loop of ../PERF-NOTES.md."""
    pos, n, count = 0, len(data), 0
    while pos < n:
        etx = data.index(b"\x03", pos)
        x = 0
        for b in data[pos + 1:etx + 1]:
            x ^= b
        if x == data[etx + 1]:
            body = data[pos + 1:etx]
            [int(v) for v in body[2:].split(b";") if v]
            count += 1
        pos = etx + 2
    return count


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


def timed(fn, data, repeat):
    runs = []
    for _ in range(repeat):
        serial_grammar().decode.cache_clear()
        t0 = time.perf_counter()
        got = fn(data)
        runs.append(time.perf_counter() - t0)
    return min(runs), max(runs), got


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    ratios = {}
    for label, distinct in (("distinct", True), ("pooled", False)):
        data, n = make_stream(args.frames, distinct=distinct)
        mb = len(data) / 1e6
        print(f"{label} stream: {n:,} frames, {mb:.1f} MB ({len(data) / n:.1f} B/frame)")
        rows = [("reference loop", reference_loop),
                ("grammar, generated, no cache", grammar_decoder),
                ("grammar, generated, cached", lambda d: grammar_decoder(d, cached=True))]
        if distinct:
            rows.append(("grammar, interpreted, no cache", interpreted_decoder))
        best = {}
        for name, fn in rows:
            lo, hi, got = timed(fn, data, args.repeat)
            best[name] = n / lo
            print(f"  {name:32} {n / lo / 1e3:7.0f} k frames/s  {mb / lo:6.1f} MB/s  "
                  f"(spread {n / hi / 1e3:.0f}-{n / lo / 1e3:.0f} k/s; {got:,} valid)")
        ref = best["reference loop"]
        for name in best:
            if name != "reference loop":
                ratios[f"{label}: {name}"] = best[name] / ref
    for name, r in ratios.items():
        note = ""
        if name == "distinct: grammar, generated, no cache":
            note = f"  <- the honest figure (aim >= 0.5: {'met' if r >= 0.5 else 'NOT met'})"
        elif "cached" in name:
            note = "  (helped by the decode cache)"
        print(f"ratio {name:42} {r:.2f}x the plain loop{note}")


if __name__ == "__main__":
    main()
