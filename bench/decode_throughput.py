"""Decode throughput: the grammar-backed stream decoder against a plain-Python reference loop,
over the same stream of mixed request frames, measured in the same run.

    python bench/decode_throughput.py [--frames 1000000]

Aim (issue 2): the grammar-backed decoder at no less than a quarter of the reference loop.
"""
from __future__ import annotations

import argparse
import random
import time

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar


def make_stream(n: int, seed: int = 1) -> tuple[bytes, int]:
    g = serial_grammar()
    rnd = random.Random(seed)
    pool = [g.encode_request("BE", [rnd.randint(-1500, 1500), rnd.randint(-1500, 1500)]) for _ in range(500)]
    pool += [g.encode_request(c) for c in ("AA", "CG", "PN", "PI", "PD", "AC1", "AC0")]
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


def grammar_decoder(data: bytes, chunk: int = 4096, cached: bool = True) -> int:
    """StreamDecoder cuts frames, SerialGrammar.decode judges each (LRC, fields, ranges).
    decode memoises by frame bytes (real traffic repeats: polls, setpoints); `cached=False`
    measures the first-sight cost too."""
    g = serial_grammar()
    dec = StreamDecoder("request")
    decode = g.decode if cached else g._decode
    count = 0
    for i in range(0, len(data), chunk):
        for ev in dec.feed(data[i:i + chunk]):
            if ev.__class__ is not FramingError and not decode(ev.raw).errors:
                count += 1
    return count


def grammar_decoder_uncached(data: bytes) -> int:
    return grammar_decoder(data, cached=False)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    args = ap.parse_args()
    data, n = make_stream(args.frames)
    mb = len(data) / 1e6
    print(f"stream: {n:,} frames, {mb:.1f} MB ({len(data) / n:.1f} B/frame)")
    results = {}
    for name, fn in (("reference loop", reference_loop), ("grammar stream decoder", grammar_decoder),
                     ("  same, no decode cache", grammar_decoder_uncached)):
        t0 = time.perf_counter()
        got = fn(data)
        dt = time.perf_counter() - t0
        results[name] = n / dt
        print(f"{name:24} {n / dt / 1e3:8.0f} k frames/s  {mb / dt:6.1f} MB/s  ({got:,} valid)")
    ratio = results["grammar stream decoder"] / results["reference loop"]
    print(f"ratio grammar/reference: {ratio:.2f} (aim >= 0.25)")
    print(f"ratio without the cache: {results['  same, no decode cache'] / results['reference loop']:.2f}")


if __name__ == "__main__":
    main()
