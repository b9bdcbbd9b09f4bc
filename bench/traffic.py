"""Serial traffic for the benchmarks: exchanges that all differ (random speeds, sensor words,
odometry), written as captures at wire speed, and the plain-Python loop that frames the same
bytes (the yardstick the replay and decode aims are ratios of)."""
from __future__ import annotations

import random

from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.spec.command import AsciiReply, BinaryReply, BVReply
from tetra_conformance.spec.fields import WIRE_LIMITS, Text10
from tetra_conformance.spec.framing import BYTE_TIME

T0_NS = 1_700_000_000 * 10**9


def _draw(rnd, g, cmd, fields):
    vals = {}
    for f in fields:
        if f.table and f.key is None:
            vals[f.name] = rnd.choice(sorted(g.profile.table(cmd.board, f.table)))
            continue
        lo, hi = g.field_range(cmd, f, vals) or WIRE_LIMITS[type(f)]
        wlo, whi = WIRE_LIMITS[type(f)]
        lo, hi = max(lo, wlo), min(hi, whi)
        v = rnd.randint(int(lo), int(hi))
        vals[f.name] = v / 10 if isinstance(f, Text10) and f.decimals else v
    return vals


def _answer(rnd, g, cmd):
    reply = cmd.reply
    if isinstance(reply, AsciiReply):
        return g.encode_reply(cmd, list(_draw(rnd, g, cmd, reply.payload.fields).values()))
    if isinstance(reply, BVReply):
        return g.encode_reply(cmd, list(_draw(rnd, g, cmd, reply.fields).values()))
    if isinstance(reply, BinaryReply):
        words = []
        for i in range(g.word_count(cmd)):
            f = reply.word(i) if len(reply.words) > 1 else reply.words[0]
            lo, hi = (f.lo, f.hi) if f is not None and f.lo is not None else (0, 65535)
            words.append(rnd.randint(int(lo), int(hi)))
        return g.encode_reply(cmd, words)
    return g.encode_reply(cmd)


def distinct_exchanges(n, seed=1, board="drive", profile=None):
    """n (request, answer) pairs of `board`, valid by the grammar, no two alike: half are
    BE/BH-style setters with random values, the rest every command that carries values."""
    profile = profile or default_profile()
    g = serial_grammar(profile.revision, profile)
    rnd = random.Random(seed)
    cmds = [c for c in g.enabled(board) if c.request.fields or not
            (c.reply.__class__.__name__ == "FlagReply")]
    setters = [c for c in cmds if len(c.request.fields) >= 2 and c.code in ("BE", "BH", "PW", "LD")] or cmds
    out, seen = [], set()
    while len(out) < n:
        cmd = rnd.choice(setters if rnd.random() < 0.5 else cmds)
        for _ in range(20):
            vals = _draw(rnd, g, cmd, cmd.request.fields)
            if all(ok(vals) for _, ok in cmd.constraints):
                break
        pair = (g.encode_request(cmd.code, list(vals.values()), board), _answer(rnd, g, cmd))
        if pair not in seen:
            seen.add(pair)
            out.append(pair)
    return out


def write_capture(path, pairs, board="drive", profile=None, frames=None, start_ns=T0_NS):
    """The pairs back to back at 115200 baud (cycled up to `frames` frames); -> (frames, bytes)."""
    from tetra_conformance.captures.writer import CaptureWriter
    profile = profile or default_profile()
    t, n = start_ns, 0
    frames = frames or 2 * len(pairs)
    with CaptureWriter(path, board=board, profile=profile.name, clock_ns=lambda: t) as w:
        while n < frames:
            for req, ans in pairs:
                w.add(board, "host_to_board", req, t)
                t += int((len(req) * BYTE_TIME + 0.0002) * 1e9)
                t += int(len(ans) * BYTE_TIME * 1e9)
                w.add(board, "board_to_host", ans, t)
                t += 100_000
                n += 2
                if n >= frames:
                    break
        nbytes = w.bytes
    return n, nbytes


def plain_loop(pairs) -> int:
    """Frame every request and answer, XOR its LRC, split an ASCII request's fields: the plain
    loop of the decode benchmark, over the same serial bytes as the capture holds."""
    ok = 0
    for raw in (x for pair in pairs for x in pair):
        b1 = raw[1]
        if b1 < 0x30:                       # binary: NUM, LRC over the data only
            num = (b1 << 8) | raw[2]
            x = 0
            for b in raw[3:3 + num]:
                x ^= b
            ok += x == raw[3 + num + 1]
            continue
        end = len(raw) - 2 if b1 < 0x41 or raw[1:3] == b"BV" else raw.index(b"\x03", 1)
        x = 0
        for b in raw[1:end + 1]:
            x ^= b
        if x == raw[end + 1]:
            if b1 >= 0x41:
                [int(v) for v in raw[3:end].split(b";") if v.isdigit()]
            ok += 1
    return ok
