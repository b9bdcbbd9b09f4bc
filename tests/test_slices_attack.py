"""Attacks on time slices (captures/slices.py): adversarial captures and cuts where a stitched
report could differ from the whole-file one. The claim under test: stitch() gives exactly
replay_file()'s JSON, or raises NotStitched.

Each regression test below is a capture that once stitched into a different report; the
property test runs a generator of hostile traffic (serial and TCP, short connections, silent
links, answers in pieces across cuts, garbage and binary NUMs, pauses, clock steps that give
many pieces one time, a stalled flush timer that leaves old messages behind newer ones, bytes
held at the end) over random cuts. SLICE_ATTACK_EXAMPLES=300 for a long run.
"""
import json
import os
import random
import struct
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from capture_traffic import PAIRS, PROFILE, T0

from tetra_conformance.captures import layout, slices
from tetra_conformance.captures.replay import replay_file
from tetra_conformance.captures.slices import NotStitched, plan_slices, replay_slice, stitch
from tetra_conformance.captures.writer import CaptureWriter
from tetra_conformance.conformance.reference_impl.tcp_robot import TcpRobot
from tetra_conformance.spec.framing import BYTE_TIME
from tetra_conformance.spec.tcp_module import KILL_TEXT

MS = 1_000_000
S = 1_000_000_000
NOT_STITCHED = Counter()   # why, over the property test's examples (pytest -s prints them)


def as_json(report):
    return json.dumps(report.to_json(), sort_keys=True)


def outcome(path, cuts, timing=False):
    """'same', or NotStitched's reason; fails the test on a stitched report that differs."""
    plan = plan_slices(str(path), cuts=cuts)
    assert plan is not None
    whole = replay_file(path, PROFILE, timing=timing)
    results = [replay_slice(plan, k, PROFILE, timing=timing) for k in range(plan.slices)]
    random.Random(len(cuts)).shuffle(results)
    try:
        got = stitch(plan, results, timing=timing)
    except NotStitched as exc:
        return str(exc)
    assert as_json(got) == as_json(whole), f"stitched at cuts {sorted(cuts)} differs"
    if timing:
        assert sorted(got.latencies) == sorted(whole.latencies)
    return "same"


def n_chunks(path):
    return len(plan_slices(str(path), cuts=[0, 1]).offsets)


# -- the regressions ----------------------------------------------------------------------

def test_a_slice_whose_exit_comes_before_its_entry(tmp_path):
    """A stalled flush timer leaves one power request behind newer drive messages, in a chunk
    of its own (its log time under the newest before it): that one-chunk slice's exit bound is
    its entry bound. Its exit checkpoint, shared with the next slice (both start fresh at the
    same drive message), came before its entry handoff (where its fresh view met the previous
    slice's): a segment that runs backwards, and the exchange between counted twice."""
    path = tmp_path / "stalled.mcap"
    clock = [T0]
    req, ans = PAIRS["drive"][0]
    preq = PAIRS["power"][0][0]
    gap = 600 * MS
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: clock[0],
                       chunk_size=1) as w:   # a chunk per message
        for k in range(12):
            t = T0 + k * gap
            clock[0] = t
            w.add("drive", "host_to_board", req, t)
            w.add("drive", "board_to_host", ans, t + 2 * MS)
            if k == 5:
                w.add("power", "host_to_board", preq, t + 1 * MS)
            if k == 6:
                w.tick(force=True)    # the only tick: the power request's group, oldest first
    plan = plan_slices(str(path), cuts=[0, 1])
    j = next(c for c in range(len(plan.offsets)) if plan.ends[c] < max(plan.ends[:c], default=0))
    assert outcome(path, [j, j + 1]) == "same"


def test_identical_pieces_at_one_time(tmp_path):
    """A wall clock stepped back: the writer gives the reads that follow one time, and a run
    of identical silent TCP requests makes identical checkpoints (same piece, same context).
    The earlier slice noted unsolicited KILL texts after the bound that the later one skipped
    (it starts at a request), so the two lists held different numbers of the run: the
    handoff took each side's last copy, and the requests between were lost."""
    path = tmp_path / "clock-step.mcap"
    slam = b"DS,2,2,SLAM,XX"
    e = T0 + S
    with CaptureWriter(path, board="tcp", profile=PROFILE.name, clock_ns=lambda: e,
                       chunk_size=1 << 20) as w:
        for i in (3, 2, 1):
            w.add("tcp/0", "client_to_module", slam, e - i * MS)
        w.tick(force=True)
        base = e + 1500 * MS          # past the cut's bound
        for i in range(5):
            w.add("tcp/0", "module_to_client", KILL_TEXT.encode(), base + i * MS)
        for _ in range(40):
            w.add("tcp/0", "client_to_module", slam, base + 100 * MS)
        for i in range(30):
            w.add("tcp/0", "client_to_module", slam, base + 101 * MS + i * MS)
    assert n_chunks(path) == 2
    assert outcome(path, [1]) == "same"


def test_an_answer_at_the_clean_cache_limit(tmp_path):
    """replay's cache of clean exchanges took an answer up to timeout + wire time in integer
    ns; the exact test (float seconds, as the slow path) may call that late. The whole-file
    replay had the exchange cached, a slice starting after its first sight had not."""
    path = tmp_path / "cache-limit.mcap"
    pairs = list(dict.fromkeys(PAIRS["drive"]))
    (q, a), others = pairs[0], [p for p in pairs[1:] if p[0] != pairs[0][0]]
    lim = int(0.1 * 1e9) + int(len(a) * BYTE_TIME * 1e9)
    t = T0
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: t,
                       chunk_size=1) as w:
        def add(link, direction, data, at):
            w.add(link, direction, data, at)
            w.tick(force=True)   # a message each: its log time is the piece's, to the ns
        add("drive", "host_to_board", q, t)
        add("drive", "board_to_host", a, t + 2 * MS)
        for k in range(450):
            t += 10 * MS
            if k == 400:   # the same exchange, answered at the cache's limit
                while not max(0.0, min((t + lim) / 1e9, (t + lim) / 1e9 - len(a) * BYTE_TIME)
                              - t / 1e9) > 0.1:
                    t += 1000
                add("drive", "host_to_board", q, t)
                add("drive", "board_to_host", a, t + lim)
                t += lim
                continue
            oq, oa = others[k % len(others)]
            add("drive", "host_to_board", oq, t)
            add("drive", "board_to_host", oa, t + 2 * MS)
    whole = replay_file(path, PROFILE)
    assert as_json(whole) == as_json(replay_file(path, PROFILE, fast=False))
    n = n_chunks(path)
    assert outcome(path, [n // 2]) == "same"


def test_a_damaged_record_between_chunks(tmp_path):
    """A message index between two chunks with a broken length: the whole-file replay stops
    there (and says so); the slices seek to the chunks by the summary and never read it."""
    from capture_traffic import write_traffic
    src = write_traffic(tmp_path / "src.mcap", 1, exchanges=600, chunk_size=2048)
    plan = plan_slices(str(src), cuts=[0, 1])
    data = bytearray(src.read_bytes())
    end3 = plan.offsets[3] + plan.lengths[3]
    assert data[end3] == 0x07   # a MESSAGE_INDEX record follows the chunk
    data[end3 + 1:end3 + 9] = struct.pack("<Q", 1 << 40)
    bad = tmp_path / "bad-index.mcap"
    bad.write_bytes(bytes(data))
    assert replay_file(bad, PROFILE).stopped is not None
    assert outcome(bad, [2, 5]) != "same"   # NotStitched (a stitch could not say it stopped)


def test_a_piece_out_of_order_inside_a_message(tmp_path):
    """The layout keeps a message's pieces in arrival order, but the reader does not check
    it: a message whose middle piece is 3 s after its log time (the last one on time) got
    past the check on the last piece only, and the slice after the cut never saw that piece."""
    path = tmp_path / "unordered.mcap"
    req, ans = PAIRS["drive"][0]
    t = T0
    with CaptureWriter(path, board="drive", profile=PROFILE.name, clock_ns=lambda: t,
                       chunk_size=1) as w:
        for k in range(800):
            w.add("drive", "host_to_board", req, t)
            w.add("drive", "board_to_host", ans, t + 2 * MS)
            w.tick(force=True)
            if k == 100:
                cid = w.channel("drive", "board_to_host")
                t1 = t + 5 * MS
                w._mcap.add_message(cid, log_time=t1, publish_time=t1, sequence=0, data=layout.pack_pieces(
                    t1, [(t1, b"\xff"), (t1 + 3 * S, b"\xfe"), (t1, b"\xfd")]))
            t += 10 * MS
    assert replay_file(path, PROFILE).by_rule.get("stray-bytes") == 3
    plan = plan_slices(str(path), cuts=[0, 1])
    m = plan.starts.index(T0 + 100 * 10 * MS + 5 * MS)   # its chunk
    outcome(path, [m + 2])   # the same report, or NotStitched


# -- the generator -----------------------------------------------------------------------

TCP_EXCHANGES = [b"DS,2,1,STATUS,XX", b"DS,2,1,AMCL,XX", b"DS,2,1,BOGUS,XX", b"DS,2,2,SLAM,XX",
                 b"DS,2,2,KILL,XX", b"DS,2,1,MAPLIST,XX"]
_ROBOT = TcpRobot()
TCP_PAIRS = [(q, _ROBOT.handle(q, 0.0)) for q in TCP_EXCHANGES]
SERIAL_GARBAGE = [b"\xff", b"\x00\xfe", b"\x02\x00\x40", b"\x02\x2f\xff", b"\x02\x01",
                  b"\x02\x30", b"\x03\x03", b"\x02AA"]


def write_hostile(path, seed, steps=300):
    """Serial and TCP traffic with faults, pauses and odd timing; -> path."""
    rnd = random.Random(seed)
    clock = [T0]
    chunk_size = rnd.choice([1, 64, 512, 2048])
    tick_p = rnd.choice([0.0, 0.1, 0.5, 1.0])   # 0: a stalled timer (groups overflow)
    tcp_live, next_tcp = [], 0
    board = rnd.choice(["drive", "power"])
    # harsh: also the faults that keep a link from ever being between exchanges again
    # (a binary NUM of 12 KB in the answers, a TCP request never answered, CRLF after answers)
    harsh = rnd.random() < 0.3
    garbage = SERIAL_GARBAGE if harsh else SERIAL_GARBAGE[:2] + SERIAL_GARBAGE[4:]
    with CaptureWriter(path, board=board, profile=PROFILE.name, clock_ns=lambda: clock[0],
                       chunk_size=chunk_size) as w:
        def add(link, direction, data, dt=0):
            clock[0] += dt
            w.add(link, direction, data, clock[0])

        for _ in range(steps):
            x = rnd.random()
            if x < 0.45:   # a serial exchange, often with a fault
                link = rnd.choice(["drive", "power", "drive"])
                req, ans = rnd.choice(PAIRS[link])
                f = rnd.random()
                add(link, "host_to_board", req, rnd.choice([0, 100_000, 2 * MS]))
                gap = int(len(req) * BYTE_TIME * 1e9) + 200_000
                if f < 0.05:
                    ans = ans[:-1] + bytes([ans[-1] ^ 1])
                elif f < 0.10:
                    gap += rnd.choice([150 * MS, 400 * MS])
                elif f < 0.15:
                    continue                                  # unanswered
                elif f < 0.25:                                # in pieces, maybe far apart
                    cuts = sorted(rnd.sample(range(1, len(ans)), min(len(ans) - 1, rnd.randint(1, 3))))
                    prev = 0
                    for c in cuts:
                        add(link, "board_to_host", ans[prev:c], gap)
                        gap = rnd.choice([100_000, 5 * MS, 60 * MS])
                        prev = c
                    ans = ans[prev:]
                elif f < 0.32:
                    add(link, rnd.choice(["board_to_host", "host_to_board"]),
                        rnd.choice(garbage), gap)
                    gap = 1 * MS
                elif f < 0.36:                                # a clock step: one time for all
                    for _ in range(rnd.randint(2, 6)):
                        add(link, "board_to_host", ans, 0)
                        add(link, "host_to_board", req, 0)
                add(link, "board_to_host", ans, gap + int(len(ans) * BYTE_TIME * 1e9))
            elif x < 0.75:   # TCP: a new connection, or one open
                if not tcp_live or rnd.random() < (0.3 if harsh else 0.05):
                    tcp_live.append(f"tcp/{next_tcp}")
                    next_tcp += 1
                link = rnd.choice(tcp_live)
                req, ans = rnd.choice(TCP_PAIRS)
                f = rnd.random()
                if f < 0.1:       # the request in pieces
                    cut = rnd.randint(1, len(req) - 1)
                    add(link, "client_to_module", req[:cut], 1 * MS)
                    add(link, "client_to_module", req[cut:], rnd.choice([1 * MS, 80 * MS]))
                elif f < 0.15:    # a run of one request at one time
                    for _ in range(rnd.randint(3, 30)):
                        add(link, "client_to_module", b"DS,2,2,SLAM,XX", 0)
                    continue
                else:
                    add(link, "client_to_module", req, 1 * MS)
                if ans is None or (harsh and f > 0.95):
                    continue      # silent, or never answered
                if harsh and f > 0.9:
                    ans = ans + b"\r\n"
                if 0.85 < f <= 0.9:
                    add(link, "module_to_client", KILL_TEXT.encode(), 1 * MS)  # unsolicited
                if 0.8 < f <= 0.85 and len(ans) > 3:
                    add(link, "module_to_client", ans[:3], 2 * MS)
                    ans = ans[3:]
                add(link, "module_to_client", ans, rnd.choice([2 * MS, 20 * MS, 1200 * MS]))
                if rnd.random() < (0.2 if harsh else 0.03):
                    tcp_live.remove(link)     # the connection closes
            elif x < 0.85:   # a pause
                clock[0] += rnd.choice([300 * MS, 1100 * MS, 2500 * MS, 6 * S])
            else:
                clock[0] += rnd.choice([1 * MS, 10 * MS, 100 * MS])
            if rnd.random() < tick_p:
                w.tick(force=True)
            else:
                w.tick()
        if rnd.random() < 0.5:   # bytes held at the end
            link = rnd.choice(["drive", "power"] + tcp_live)
            if link.startswith("tcp"):
                add(link, rnd.choice(["client_to_module", "module_to_client"]), b"DS,2,1,STA", 1 * MS)
            else:
                add(link, rnd.choice(["host_to_board", "board_to_host"]), b"\x02A", 1 * MS)
    return path


@settings(max_examples=int(os.environ.get("SLICE_ATTACK_EXAMPLES", 20)), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), timing=st.booleans(),
       overrun=st.sampled_from([slices.MAX_OVERRUN, 40, 10**6]), data=st.data())
def test_hostile_captures_stitch_or_say_why(tmp_path, monkeypatch, seed, timing, overrun, data):
    """Tiny chunks make the default read-on (MAX_OVERRUN chunks) short in time: a slow link
    then finds no checkpoint. Any read-on must keep the claim; a longer one stitches more."""
    monkeypatch.setattr(slices, "MAX_OVERRUN", overrun)
    path = write_hostile(tmp_path / f"h{seed}.mcap", seed)
    n = n_chunks(path) if plan_slices(str(path), cuts=[0, 1]) else 0
    if n < 2:
        return
    cuts = data.draw(st.lists(st.integers(1, n - 1), min_size=1, max_size=min(n - 1, 12),
                              unique=True))
    NOT_STITCHED[outcome(path, cuts, timing=timing).split(":")[0]] += 1


@pytest.fixture(scope="module", autouse=True)
def _say_how_often_not_stitched():
    yield
    if NOT_STITCHED:
        total = sum(NOT_STITCHED.values())
        print(f"\nhostile captures: {NOT_STITCHED['same']}/{total} stitched; not stitched:",
              dict(Counter({k: v for k, v in NOT_STITCHED.items() if k != "same"}).most_common(8)))
