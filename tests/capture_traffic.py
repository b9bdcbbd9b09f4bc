"""Captures of both boards' links at wire speed, with the faults replay reports, for the
tests of slicing and of replay on a cluster (many small chunks: many places to cut)."""
from __future__ import annotations

import random

from tetra_conformance.captures.make_samples import every_command
from tetra_conformance.captures.writer import CaptureWriter
from tetra_conformance.conformance.reference_impl.serial_server import make_board
from tetra_conformance.spec import default_profile
from tetra_conformance.spec.framing import BYTE_TIME

PROFILE = default_profile()
T0 = 1_700_000_000 * 10**9


def _pairs(board):
    model, now, out = make_board(board, profile=PROFILE), 0.0, []
    for req in every_command(board, PROFILE):
        model.receive(req, now)
        now += 0.001
        ans = model.poll(now)
        if ans:
            out.append((req, ans))
    return out


PAIRS = {b: _pairs(b) for b in ("drive", "power")}


def write_traffic(path, seed, exchanges=3000, chunk_size=16 * 1024):
    """Both boards' links, polled back to back at wire speed, with the faults replay reports
    (bad LRC, late and missing answers, stray bytes, answers in pieces) and pauses between."""
    rnd, t = random.Random(seed), T0
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: t,
                       chunk_size=chunk_size) as w:
        for _ in range(exchanges):
            link = "drive" if rnd.random() < 0.7 else "power"
            req, ans = rnd.choice(PAIRS[link])
            x = rnd.random()
            w.add(link, "host_to_board", req, t)
            t += int(len(req) * BYTE_TIME * 1e9) + 200_000
            if x < 0.02:
                ans = ans[:-1] + bytes([ans[-1] ^ 1])           # a bad LRC
            elif x < 0.04:
                t += 300_000_000                                  # late
            elif x < 0.06:
                continue                                          # no answer
            elif x < 0.08:
                w.add(link, "board_to_host", ans[:3], t)          # in two pieces
                t += 5_000_000
                ans = ans[3:]
            elif x < 0.09:
                w.add(link, "board_to_host", b"\xff\x00", t)      # stray bytes
                t += 1_000_000
            t += int(len(ans) * BYTE_TIME * 1e9)
            w.add(link, "board_to_host", ans, t)
            t += 100_000
            if rnd.random() < 0.003:
                t += rnd.choice((500_000_000, 3_000_000_000))    # a pause, across a cut or not
    return path
