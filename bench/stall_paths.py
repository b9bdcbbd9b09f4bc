"""Where an answer's time goes on a busy host, and how much of it the harness's stall measure
(transport/stall.py) sees: our drive board on a pty in this process (as `check drive` runs
it), one AA at a time through the suite's SerialLink.

    python bench/stall_paths.py [--n 2000]

Each answer's first byte is split, from the board's own timestamps, into the way to the board
(request written -> board read it), the board (read -> answer written) and the way back (answer
written -> harness read it); beside it, the stall measured over the exchange, by part: the
harness's threads, our board's thread, the tty layer (its kernel workers, the canary).
`unexplained` is what a late answer would be blamed on the board for: first byte less the
stall measured. Run it with CPU burners beside it (`python3 -c 'while True: pass' &`, twice); on a quiet machine
every figure is small. The same request every time (a repetition; nothing is cached on the way).
"""
from __future__ import annotations

import argparse
import bisect

from tetra_conformance.conformance.links import SerialLink
from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.transport.stall import monitor


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    seen = []   # (board's monotonic s, "rx" | "tx")
    server = start_pty_board("drive", profile=default_profile(),
                             observer=lambda t, d, data, **_: seen.append((t, d)))
    link = SerialLink(server.path)
    monitor().watch_thread(server.thread.native_id)
    req = serial_grammar().encode_request("AA")
    rows = []
    try:
        link.exchange(req, 2.0)   # warm-up
        watch = monitor()
        for _ in range(args.n):
            m0 = watch.mark()   # (over the whole exchange: an AA answer ends soon after its first byte)
            ex = link.exchange(req, 0.3)
            ex.parts = watch.between(m0, watch.mark())
            rows.append((link.t0 + ex.t_sent if ex.first_byte is not None else None, ex))
        parts = _split(rows, seen)
    finally:
        link.close()
        server.shutdown()
    answered = [p for p in parts if p]
    missed = len(rows) - len(answered)
    q = lambda xs, f: sorted(xs)[min(len(xs) - 1, int(f * len(xs)))] * 1e3  # noqa: E731
    first = [p["first"] for p in answered]
    print(f"{len(rows)} AA over a pty, our board in this process: {missed} unanswered within "
          f"300 ms; first byte median {q(first, .5):.2f} ms, p99 {q(first, .99):.2f} ms, "
          f"max {max(first) * 1e3:.1f} ms")
    for key in ("to_board", "in_board", "back"):
        xs = [p[key] for p in answered if key in p]
        print(f"  {key:9} p99 {q(xs, .99):6.2f} ms  max {max(xs) * 1e3:6.1f} ms")
    with_k = [p["first"] - p["stall"].total for p in answered]
    without_k = [p["first"] - p["stall"].total + p["stall"].kernel for p in answered]
    print(f"unexplained (first byte less the stall measured): max {max(with_k) * 1e3:.1f} ms; "
          f"without the tty layer counted, max {max(without_k) * 1e3:.1f} ms")
    print("slowest answers: first byte = to board + in board + back | stall measured: harness, "
          "board thread, tty layer (ms)")
    for p in sorted(answered, key=lambda p: -p["first"])[:5]:
        s = p["stall"]
        print(f"  {p['first'] * 1e3:6.1f} = {p.get('to_board', 0) * 1e3:5.1f} + "
              f"{p.get('in_board', 0) * 1e3:4.1f} + {p.get('back', 0) * 1e3:5.1f} | "
              f"{s.harness * 1e3:5.1f}, {s.target * 1e3:5.1f}, {s.kernel * 1e3:5.1f}")


def _split(rows, seen):
    """Each exchange's first byte, split by the board's own read and write times."""
    times = [t for t, _ in seen]
    out = []
    for start, ex in rows:
        if start is None:
            out.append(None)
            continue
        first = ex.first_byte
        p = {"first": first, "stall": ex.parts}
        i = bisect.bisect_left(times, start)
        rx = next((t for t, d in seen[i:] if d == "rx"), None)
        tx = next((t for t, d in seen[i:] if d == "tx"), None)
        if rx is not None and tx is not None and rx <= tx <= start + first:
            p.update(to_board=rx - start, in_board=tx - rx, back=start + first - tx)
        out.append(p)
    return out


if __name__ == "__main__":
    main()
