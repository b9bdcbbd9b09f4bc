"""MCAP captures: the piece layout, the recorder (a real subprocess between a pyserial client
and a reference board's pty, or a TCP proxy), replay and its rules, hexlog import, and files
cut short or corrupted."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import serial
from hypothesis import given, settings, strategies as st

from tetra_conformance.captures import layout
from tetra_conformance.captures.make_samples import every_command
from tetra_conformance.captures.reader import CaptureError, Pieces, read_capture
from tetra_conformance.captures.replay import RULES, replay_file
from tetra_conformance.captures.writer import CaptureWriter
from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec import FramingError, StreamDecoder, default_profile, serial_grammar
from tetra_conformance.spec.framing import frame_ascii_reply_fast

PROFILE = default_profile()
G = serial_grammar()
SAMPLES = Path(__file__).resolve().parents[1] / "captures" / "samples"


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                          capture_output=True, text=True, timeout=120, **kw)


def streams(path):
    """What each direction carried, reassembled from the pieces in file order."""
    out = {}
    for item in read_capture(path):
        if isinstance(item, Pieces):
            out[(item.link, item.direction)] = out.get((item.link, item.direction), b"") + \
                b"".join(d for *_, d in item.pieces)
    return out


# --- layout -----------------------------------------------------------------------------------

@given(st.lists(st.tuples(st.integers(0, 200_000_000), st.binary(max_size=300)), max_size=50))
def test_pieces_round_trip(items):
    t0 = 10**18
    pieces, t = [], t0
    for dt, data in items:
        t += dt
        pieces.append((t, data))
    back = layout.unpack_pieces(t0, layout.pack_pieces(t0, pieces))
    assert [d for _, d in back] == [d for _, d in pieces]
    assert all(abs(a - b) < 1000 for (a, _), (b, _) in zip(back, pieces))  # microsecond grain


@given(st.binary(max_size=64))
def test_garbage_messages_raise_only_the_layout_error(data):
    try:
        layout.unpack_pieces(0, data)
    except layout.LayoutError as exc:
        assert str(exc)


# --- the serial recorder, as a user runs it -----------------------------------------------------

class Recording:
    """`tetra-conform record drive --device <board pty> --pty -o FILE` in a subprocess."""

    def __init__(self, tmp_path, board="drive", **board_kw):
        self.board = start_pty_board(board, profile=PROFILE, **board_kw)
        self.path = tmp_path / "session.mcap"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tetra_conformance", "record", board, "--device", self.board.path,
             "--pty", "-o", str(self.path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert line.startswith("host port: "), line + self.proc.stderr.read()
        self.host = serial.Serial(line.split(": ", 1)[1].strip(), 115200, timeout=2)
        self.sent, self.received = b"", b""
        self.name = board

    def ask(self, req):
        self.host.write(req)
        self.sent += req
        dec, got = StreamDecoder("reply"), b""
        while True:
            chunk = self.host.read(1)
            assert chunk, f"no answer to {req.hex(' ')}"
            chunk += self.host.read(self.host.in_waiting)
            got += chunk
            if any(not isinstance(e, FramingError) for e in dec.feed(chunk)):
                break
        self.received += got
        return got

    def stop(self, sig=signal.SIGINT):
        self.host.close()
        self.proc.send_signal(sig)
        self.proc.wait(10)
        self.board.shutdown()
        return self.proc.returncode


def test_a_recorded_session_replays_every_frame_in_order_without_violation(tmp_path):
    rec = Recording(tmp_path)
    reqs = every_command("drive", PROFILE)
    for req in reqs:
        rec.ask(req)
    assert rec.stop() == 0
    got = streams(rec.path)
    assert got[("drive", "host_to_board")] == rec.sent
    assert got[("drive", "board_to_host")] == rec.received
    report = replay_file(rec.path, PROFILE)
    assert report.stopped is None and not report.violations, report.violations[:3]
    assert sum(report.frames.values()) == len(reqs)
    r = cli("replay", rec.path)
    assert r.returncode == 0 and "0 violation(s)" in r.stdout


def test_a_faulty_board_recorded_shows_the_violations_its_faults_cause(tmp_path):
    rec = Recording(tmp_path, faults=["lrc-wrong-bytes", "stray-prefix"])
    for req in every_command("drive", PROFILE)[:6]:
        rec.ask(req)
    assert rec.stop(signal.SIGTERM) == 0
    rules = replay_file(rec.path, PROFILE).by_rule
    assert rules["bad-lrc"] == 6 and rules["stray-bytes"] == 6
    j = tmp_path / "r.json"
    r = cli("replay", rec.path, "--json", j, "--junit", tmp_path / "r.xml")
    assert r.returncode == 1
    data = json.loads(j.read_text())["files"][0]
    assert data["violations_per_rule"] == {"bad-lrc": 6, "stray-bytes": 6}
    assert data["violations"][0]["around"] and "LRC" in " ".join(v["detail"] for v in data["violations"])
    assert 'name="bad-lrc"' in (tmp_path / "r.xml").read_text()


def test_a_killed_recorder_leaves_a_file_that_replays_up_to_the_last_second(tmp_path):
    rec = Recording(tmp_path)
    reqs = every_command("drive", PROFILE)[:10]
    for req in reqs:
        rec.ask(req)
    # The guarantee under test is about wall time: what came a second before the kill is kept.
    time.sleep(1.0)
    rec.proc.kill()
    rec.proc.wait(10)
    rec.host.close()
    rec.board.shutdown()
    report = replay_file(rec.path, PROFILE)
    assert sum(report.frames.values()) == len(reqs)
    assert not report.violations
    assert report.stopped is not None  # no footer: the report says where it stopped
    r = cli("replay", rec.path)
    assert r.returncode == 2 and "read stopped at byte" in r.stdout and "Traceback" not in r.stderr


def test_record_refuses_to_overwrite_and_names_a_missing_device(tmp_path):
    f = tmp_path / "keep.mcap"
    f.write_bytes(b"precious")
    r = cli("record", "drive", "--device", tmp_path / "nope", "-o", f)
    assert r.returncode == 2 and "exists" in r.stderr and f.read_bytes() == b"precious"
    r = cli("record", "drive", "--device", tmp_path / "nope", "-o", tmp_path / "new.mcap")
    assert r.returncode == 2 and "cannot open" in r.stderr and "Traceback" not in r.stderr


def test_the_tcp_recorder_proxies_and_records_each_connection(tmp_path):
    server, (host, port), stop = start_tcp_thread(state_dir=tmp_path, quiet=True)
    out = tmp_path / "tcp.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "record", "tcp", "--upstream",
                             f"{host}:{port}", "-o", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("listening on "), line + proc.stderr.read()
        lhost, lport = line.split()[-1].rsplit(":", 1)
        import socket
        answers = []
        for _ in range(2):
            with socket.create_connection((lhost, int(lport)), timeout=3) as s:
                s.sendall(b"DS,2,1,STATUS,XX")
                answers.append(s.recv(4096))
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(10) == 0
    finally:
        stop()
    assert all(a.startswith(b"DS,6,STATUS") for a in answers)
    report = replay_file(out, PROFILE)
    assert not report.violations and report.frames["STATUS"] == 2
    assert {k for k in streams(out)} == {(f"tcp/{n}", d) for n in (0, 1)
                                         for d in layout.TCP_DIRECTIONS}


# --- replay rules, each shown to fire on a capture made to break it ------------------------------

def _capture(tmp_path, pieces, board="drive"):
    path = tmp_path / "made.mcap"
    with CaptureWriter(path, board=board) as w:
        for t_ms, direction, data in pieces:
            w.add(board, direction, data, 10**18 + int(t_ms * 1e6))
    return path


# the default profile's idle AA: error bytes 0x30 (PROTOCOL.md §8; the manual's example has 0x32)
AA, AA_OK = G.encode_request("AA"), bytes.fromhex("02 30 2c 30 2c 30 30 30 30 30 03 33")
CG, OK = G.encode_request("CG"), bytes.fromhex("02 30 03 33")
CASES = {
    "bad-lrc": [(0, "host_to_board", CG[:-1] + b"\x00"), (1, "board_to_host", b"\x02\x31\x03\x32")],
    "malformed": [(0, "host_to_board", b"\x02BE1x;2\x03" + bytes([0x02 ^ 0x42 ^ 0x45 ^ 0x31 ^ 0x78 ^ 0x3b ^ 0x32 ^ 0x03 ^ 0x02])),
                  (1, "board_to_host", b"\x02\x31\x03\x32")],
    "unknown-command": [(0, "host_to_board", b"\x02QQ\x03" + bytes([0x51 ^ 0x51 ^ 0x03])),
                        (1, "board_to_host", b"\x02\x31\x03\x32")],
    "out-of-range": [(0, "host_to_board", G.encode_request("BE", (9999, 0), "drive")),
                     (1, "board_to_host", b"\x02\x32\x03\x31")],
    "wrong-shape": [(0, "host_to_board", G.encode_request("XL", (30,), "drive")),
                    (1, "board_to_host", OK)],
    "unanswered": [(0, "host_to_board", CG), (5, "host_to_board", CG), (6, "board_to_host", OK)],
    "late-answer": [(0, "host_to_board", CG), (150, "board_to_host", OK)],
    "unsolicited-answer": [(0, "board_to_host", OK)],
    "stray-bytes": [(0, "host_to_board", b"\xff\x00" + CG), (1, "board_to_host", OK)],
}


def test_the_rule_table_and_the_cases_match():
    assert set(CASES) == set(RULES)


@pytest.mark.parametrize("rule", sorted(CASES))
def test_each_replay_rule_fires_on_a_capture_that_breaks_it(tmp_path, rule):
    rep = replay_file(_capture(tmp_path, CASES[rule]), PROFILE)
    assert rep.by_rule.get(rule), (rule, [(v.rule, v.detail) for v in rep.violations])


def test_a_clean_exchange_has_no_violation(tmp_path):
    rep = replay_file(_capture(tmp_path, [(0, "host_to_board", AA), (1, "board_to_host", AA_OK),
                                          (3, "host_to_board", CG[:2]), (3.2, "host_to_board", CG[2:]),
                                          (4, "board_to_host", OK[:1]), (4.1, "board_to_host", OK[1:])]),
                      PROFILE)
    assert not rep.violations and rep.frames == {"AA": 1, "CG": 1}


# --- samples, import, bad files -----------------------------------------------------------------

def test_the_samples_replay_as_their_names_say():
    files = sorted(SAMPLES.glob("*.mcap"))
    assert len(files) >= 5
    for f in files:
        rep = replay_file(f, PROFILE)
        assert rep.stopped is None and sum(rep.frames.values()) > 0, f.name
        if "faulty" in f.name:
            assert set(rep.by_rule) == {"late-answer", "bad-lrc"}, f.name
        else:
            assert not rep.violations, (f.name, rep.violations[:2])
    r = cli("replay", *files)
    assert r.returncode == 1


HEXLOG = """vendor test tool 1.2 -- session start
<<— [02] 43 47 [03] 07
—>> [02] 30 [03] 33
<<— [02] 41 41 [03] 03
—>> [02] 30 2c 32 2c 32 30 30 30 30 [03] 33
"""


def test_hexlog_import_then_replay(tmp_path):
    log, out = tmp_path / "tool.log", tmp_path / "tool.mcap"
    log.write_text(HEXLOG, encoding="utf-8")
    r = cli("import", "hexlog", log, "-o", out, "--board", "drive")
    assert r.returncode == 0 and "4 frames" in r.stdout and "skipped 1 lines without an arrow" in r.stdout
    got = streams(out)
    assert got[("drive", "host_to_board")] == CG + AA
    assert cli("replay", out).returncode == 0
    log.write_text(HEXLOG + "<<— [02] 43 4G [03] 07\n", encoding="utf-8")
    r = cli("import", "hexlog", log, "-o", tmp_path / "other.mcap", "--board", "drive")
    assert r.returncode == 2 and "line 6: token 3 '4G'" in r.stderr


def _sample_bytes():
    return (SAMPLES / "drive-every-command.mcap").read_bytes()


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_truncated_files_give_a_partial_report_never_a_traceback(tmp_path_factory, data):
    raw = _sample_bytes()
    cut = data.draw(st.integers(0, len(raw) - 1))
    path = tmp_path_factory.mktemp("cut") / "cut.mcap"
    path.write_bytes(raw[:cut])
    try:
        rep = replay_file(path, PROFILE)
    except CaptureError as exc:
        assert cut <= 8 and "not an MCAP file" in str(exc)
        return
    assert rep.stopped is not None and rep.stopped.offset <= cut


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_corrupted_files_give_a_clear_error_never_a_traceback(tmp_path_factory, data):
    raw = bytearray(_sample_bytes())
    for _ in range(data.draw(st.integers(1, 8))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
    path = tmp_path_factory.mktemp("bad") / "bad.mcap"
    path.write_bytes(bytes(raw))
    try:
        replay_file(path, PROFILE)
    except CaptureError:
        pass


def test_replay_of_unreadable_files_exits_2_naming_the_file(tmp_path):
    (tmp_path / "text.mcap").write_text("not mcap at all")
    r = cli("replay", tmp_path / "text.mcap", tmp_path / "missing.mcap")
    assert r.returncode == 2 and "not an MCAP file" in r.stderr and "missing.mcap" in r.stderr
    assert "Traceback" not in r.stderr
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(_sample_bytes()[:900])
    r = cli("replay", cut)
    assert r.returncode == 2 and "read stopped at byte" in r.stdout


EXCHANGES = [(G.encode_request("CG"), OK), (AA, AA_OK), (G.encode_request("XL", (30,), "drive"), OK),
             (G.encode_request("CG"), b"\x02\x31\x03\x33"), (b"\xff" + AA, AA_OK), (AA, b""),
             # error FLAGs with a right LRC: the grammar reads them, the exchange judge does not
             # take them (the fast path once counted them clean)
             (G.encode_request("CG"), frame_ascii_reply_fast(0x31)), (AA, frame_ascii_reply_fast(0x34)),
             (G.encode_request("BE", (10, 10), "drive"), frame_ascii_reply_fast(0x32))]


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(range(len(EXCHANGES))), st.sampled_from([1, 5, 150])),
                min_size=1, max_size=60))
def test_the_fast_path_judges_exactly_as_the_slow_one(tmp_path_factory, plan):
    pieces, t = [], 0.0
    for which, latency_ms in plan:
        req, ans = EXCHANGES[which]
        pieces.append((t, "host_to_board", req))
        if ans:
            pieces.append((t + latency_ms, "board_to_host", ans))
        t += latency_ms + 2
    path = _capture(tmp_path_factory.mktemp("fast"), pieces)
    fast, slow = replay_file(path, PROFILE), replay_file(path, PROFILE, fast=False)
    assert [v.to_json() for v in fast.violations] == [v.to_json() for v in slow.violations]
    assert fast.frames == slow.frames


def test_the_decoded_channel_has_a_json_schema_and_one_message_per_frame(tmp_path):
    from mcap.reader import make_reader
    board = start_pty_board("drive", profile=PROFILE)
    out = tmp_path / "dec.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "record", "drive", "--device",
                             board.path, "--decoded", "-o", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        host = serial.Serial(proc.stdout.readline().split(": ", 1)[1].strip(), 115200, timeout=2)
        for req in (CG, AA):
            host.write(req)
            want = OK if req == CG else AA_OK
            assert host.read(len(want)) == want
        host.close()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        board.shutdown()
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["tetra.Frame"].encoding == "jsonschema"
        msgs = [json.loads(m.data) for _, ch, m in reader.iter_messages(topics=["/tetra/drive/decoded"])]
    assert [(m["direction"], m["command"]) for m in msgs] == [
        ("host_to_board", "CG"), ("board_to_host", "CG"), ("host_to_board", "AA"), ("board_to_host", "AA")]
    assert msgs[3]["fields"]["estop"] == 0 and not any(m["errors"] for m in msgs)
    assert not replay_file(out, PROFILE).violations  # the raw channels replay as before


def test_a_report_path_in_a_missing_folder_is_refused_before_the_work(tmp_path):
    r = cli("replay", SAMPLES / "drive-every-command.mcap", "--json", tmp_path / "no" / "r.json")
    assert r.returncode == 2 and "does not exist" in r.stderr and "Traceback" not in r.stderr
    r = cli("record", "drive", "--device", tmp_path / "nope", "-o", tmp_path / "x.mcap")
    assert r.returncode == 2 and not (tmp_path / "x.mcap").exists()  # no empty file left behind


def test_the_samples_are_what_make_samples_makes(tmp_path):
    """The checked-in samples are current: making them again changes no byte (they follow the
    grammar and the default profile, so a change to either shows here)."""
    import subprocess
    import sys
    from tetra_conformance.captures.make_samples import HERE
    r = subprocess.run([sys.executable, "-m", "tetra_conformance.captures.make_samples", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    made = sorted(p.name for p in tmp_path.iterdir())
    assert made and made == sorted(p.name for p in HERE.iterdir() if p.name in made)
    stale = [n for n in made if (tmp_path / n).read_bytes() != (HERE / n).read_bytes()]
    assert not stale, f"stale samples {stale}: run python -m tetra_conformance.captures.make_samples"
