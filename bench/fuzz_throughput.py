"""Fuzz campaign throughput: exec/s in-process against the board models (simulated time), over
a pty against the reference board (its own process), and against a reference board paced at
115200 baud (`--line-rate`): how much of the link the campaign keeps busy.

    python bench/fuzz_throughput.py [--cases 20000] [--pty-cases 3000]

Aims (issue 6): at least 20,000 exec/s in-process; at least 90 % of the link.
"""
from __future__ import annotations

import argparse

from tetra_conformance.fuzz.campaign import Campaign
from tetra_conformance.fuzz.generate import SerialGenerator
from tetra_conformance.fuzz.openers import opener_for
from tetra_conformance.fuzz.oracle import SerialOracle
from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.spec.framing import BYTE_TIME


PAUSED_KINDS = {"truncate", "byte-by-byte"}  # inputs that wait out (parts of) inter-byte timeouts


def campaign(board, target, cases, line_rate=False, without_pauses=False):
    p = default_profile()
    g = serial_grammar(p.revision, p)
    gen = SerialGenerator(g, board, p, real_link=target != "model")
    if without_pauses:
        gen._weights = [0 if n in PAUSED_KINDS else w for n, w in zip(gen._names, gen._weights)]
    c = Campaign(board=board, opener=opener_for(board, target, p, p.revision, (), line_rate),
                 oracle=SerialOracle(g, board, p), generator=gen, seed=1, cases=cases)
    s = c.run()
    assert not s.findings, [f.detail for f in s.findings]
    if s.unconfirmed:
        print(f"  ({len(s.unconfirmed)} timing anomaly not confirmed on replay: "
              f"{s.unconfirmed[0].detail})")
    return s


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=20000)
    ap.add_argument("--pty-cases", type=int, default=3000)
    args = ap.parse_args()
    for board in ("power", "drive"):
        s = campaign(board, "model", args.cases)
        print(f"in-process {board:5}: {s.cases} cases in {s.seconds:.2f} s = {s.exec_per_s:,.0f} exec/s "
              f"(aim 20,000: {s.exec_per_s / 20000:.2f}x)")
    for board in ("power", "drive"):
        s = campaign(board, "reference", args.pty_cases)
        print(f"pty        {board:5}: {s.cases} cases in {s.seconds:.2f} s = {s.exec_per_s:,.0f} exec/s "
              f"({s.paused:.2f} s of it pauses the inputs ask for)")
    for label, no_pauses in (("default mix", False), ("without the pausing inputs", True)):
        s = campaign("drive", "reference", args.pty_cases, line_rate=True, without_pauses=no_pauses)
        # The reference paces what it sends; what we write into the pty arrives at once. A real
        # line carries both at 115200, one after the other (request, then answer): project the
        # run onto one by adding the requests' wire time.
        w_in, w_out = s.bytes_in * BYTE_TIME, s.bytes_out * BYTE_TIME
        projected = (w_in + w_out) / (s.seconds + w_out)
        print(f"line rate  drive, {label}: {s.cases} cases in {s.seconds:.2f} s; answers "
              f"{s.bytes_in} bytes = {w_in:.2f} s of wire, requests {s.bytes_out} bytes = "
              f"{w_out:.2f} s: on a real line the link would be busy {projected:.0%} of the "
              f"run (aim 90 %)")

if __name__ == "__main__":
    main()
