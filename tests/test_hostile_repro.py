"""The attacks of issue 15, each as the issue writes it: every one ends with exit 1 or 2 and one
clear line, in seconds, in bounded memory (tests/hostile.py measures both)."""
import pytest

from hostile import assert_handled, error_lines, run_cli
from hostile_files import bomb_capture


# --- 1. a decompression bomb in a capture chunk ---------------------------------------------------

@pytest.mark.parametrize("claimed", [0, 1000])
def test_replay_of_a_decompression_bomb_stops_at_the_claimed_size(tmp_path, claimed):
    bomb = tmp_path / "bomb.mcap"
    offset = bomb_capture(bomb, claimed=claimed, inflated=1 << 30)  # 32 KB that inflates to 1 GiB
    assert bomb.stat().st_size < 40_000
    r = run_cli(["replay", bomb])
    assert_handled(r, megabytes=100)
    assert r.rc == 2
    assert any(f"chunk at byte {offset} claims {claimed} bytes" in line and "bomb" in line
               for line in r.out.splitlines())  # one line, wherever the terminal ends
    assert r.seconds < 5


def test_reader_names_the_bomb_chunk(tmp_path):
    from tetra_conformance.captures.reader import Stopped, read_capture
    bomb = tmp_path / "bomb.mcap"
    offset = bomb_capture(bomb, claimed=100, inflated=8 << 20)
    items = list(read_capture(bomb))
    assert isinstance(items[-1], Stopped)
    assert f"chunk at byte {offset} claims 100 bytes" in items[-1].reason
    assert "decompression bomb" in items[-1].reason


# --- 3. a number of more than 4300 digits (Python's int-string limit) -----------------------------

HUGE = "9" * 5000


@pytest.mark.parametrize("message", [
    f"DS,3,2,SOUT,{HUGE},1,XX",        # an int field
    f"DS,{HUGE},2,SPEED,1.0,XX",       # LEN
    f"DS,3,{HUGE},SPEED,1.0,XX",       # MOD
    f"DS,3,2,SPEED,{HUGE},XX",         # a float field (would be inf)
])
def test_decode_of_a_5000_digit_number_is_a_violation_not_a_crash(message):
    r = run_cli(["decode", "--board", "tcp", message])
    assert_handled(r)
    assert r.rc in (1, 2)
    assert "5000 characters" in r.out + r.err


def _tcp_capture(path, requests):
    from tetra_conformance.captures.writer import CaptureWriter
    with CaptureWriter(path, board="tcp") as w:
        for i, req in enumerate(requests):
            w.add("tcp/0", "client_to_module", req, 10**18 + i * 10**8)
            w.add("tcp/0", "module_to_client", b"NAK", 10**18 + i * 10**8 + 10**6)
    return path


def test_replay_of_a_5000_digit_number_exits_1(tmp_path):
    path = _tcp_capture(tmp_path / "huge.mcap", [f"DS,3,2,SOUT,{HUGE},1,XX".encode(),
                                                 f"DS,{HUGE},1,STATUS,XX".encode()])
    r = run_cli(["replay", path])
    assert_handled(r)
    assert r.rc == 1


@pytest.fixture
def tcp_module(tmp_path):
    from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
    server, addr, stop = start_tcp_thread(state_dir=tmp_path / "state", quiet=True)
    yield server, addr
    stop()


def _ask(addr, data, timeout=3.0):
    import socket
    with socket.create_connection(addr, timeout=timeout) as s:
        s.sendall(data)
        got = b""
        try:
            while True:
                piece = s.recv(4096)
                if not piece:
                    return got, True
                got += piece
                if got.endswith((b",XX", b"NAK")):
                    return got, False
        except socket.timeout:
            return got, False


def test_serve_tcp_naks_a_5000_digit_number_and_keeps_serving(tcp_module):
    server, addr = tcp_module
    assert _ask(addr, f"DS,3,2,SOUT,{HUGE},1,XX".encode())[0] == b"NAK"
    assert _ask(addr, f"DS,{HUGE},1,STATUS,XX".encode())[0] == b"NAK"
    assert _ask(addr, b"DS,2,1,STATUS,XX")[0].startswith(b"DS,6,STATUS")


def test_serve_tcp_refuses_a_request_past_4096_bytes_even_when_it_ends(tcp_module):
    server, addr = tcp_module
    # padded to 8 KB, STATUS would be answered if the message were read at all
    assert _ask(addr, b" " * 8000 + b"DS,2,1,STATUS,XX")[0] == b"NAK"
    assert _ask(addr, b"DS,2,1,STATUS,XX")[0].startswith(b"DS,6,STATUS")
    got, closed = _ask(addr, b"DS,2,1,STATUS" + b"0" * 8000)  # one that never ends: dropped
    assert got == b"" and closed


# --- 4. a name with a trailing newline ------------------------------------------------------------

def test_a_name_with_a_trailing_newline_is_no_name(tcp_module, tmp_path):
    server, addr = tcp_module
    assert _ask(addr, b"DS,3,2,MSV,nl\n,XX")[0] == b"NAK"
    assert not (tmp_path / "state" / "maps").exists() or \
        not list((tmp_path / "state" / "maps").iterdir())
    assert b"nl" not in _ask(addr, b"DS,2,1,MAPLIST,XX")[0]


def test_decode_refuses_a_line_feed_inside_a_field():
    r = run_cli(["decode", "--board", "tcp", "DS,3,MAPLIST,nl\n,other,XX"])
    assert_handled(r)
    assert r.rc == 1 and "byte 15: control character 0x0A" in r.out


# --- 8. decode --board tcp with a byte that is not UTF-8 ------------------------------------------

def test_decode_tcp_with_a_non_utf8_byte_in_its_argument():
    # what Python makes of the byte 0xFF in argv (PEP 383 surrogateescape)
    arg = b"DS,2,1,STAT\xffUS,XX".decode("utf-8", "surrogateescape")
    r = run_cli(["decode", "--board", "tcp", arg])
    assert_handled(r)
    assert r.rc in (1, 2) and "STAT" in r.out


def test_decode_tcp_stream_of_a_missing_file_is_one_line(tmp_path):
    r = run_cli(["decode", "--board", "tcp", "--stream", tmp_path / "nope.txt"])
    assert_handled(r)
    assert r.rc == 2 and error_lines(r) == [f"error: {tmp_path / 'nope.txt'}: No such file or directory"]


# --- 5. import hexlog with a huge time stamp ------------------------------------------------------

@pytest.mark.parametrize("stamp", ["99999999999999999999999", "9" * 5000, "99999999999999999:00:01",
                                   "99999999999.5"])
def test_import_hexlog_with_a_huge_time_stamp_leaves_no_file(tmp_path, stamp):
    log = tmp_path / "tool.log"
    log.write_text(f"0.000 <<— [02] 43 47 [03] 07\n{stamp} —>> [02] 30 [03] 33\n")
    out = tmp_path / "out.mcap"
    for _ in range(2):  # the rerun says the same, not "exists; give --force"
        r = run_cli(["import", "hexlog", log, "-o", out, "--board", "power"])
        assert_handled(r)
        assert r.rc == 2 and len(error_lines(r)) == 1
        assert "line 2: time stamp" in r.err and not out.exists()


# --- 6. spec diff with a malicious grammar file or approval file ----------------------------------

def _grammar_file(tmp_path, mutate=None, text=None):
    import json
    from tetra_conformance.spec.snapshot import snapshot
    path = tmp_path / "evil.json"
    if text is None:
        snap = snapshot("manual")
        mutate(snap["commands"])
        text = json.dumps(snap)
    path.write_text(text)
    return path


def _set(key, *where_value):
    def mutate(commands):
        *where, value = where_value
        node = commands[key]
        for k in where[:-1]:
            node = node[k]
        node[where[-1]] = value
    return mutate


@pytest.mark.parametrize("mutate,text,place", [
    (None, "[" * 100_000 + "]" * 100_000, "nested too deep"),
    (None, '{"format": 1, "commands": {"tcp.X": {"mod": ' + "7" * 5000 + "}}}", "5000 digits"),
    (_set("tcp.SPEED", "request", 5), None, 'commands[\'tcp.SPEED\'].request: expected an object, got 5'),
    (_set("tcp.SPEED", "request", "fields", "abc"), None,
     "commands['tcp.SPEED'].request.fields: expected a list, got 'abc'"),
    (lambda c: c["tcp.SPEED"]["request"]["fields"][0].__setitem__("range", ["a", {}]), None,
     "commands['tcp.SPEED'].request.fields[0].range[0]: expected a number, got 'a'"),
    (lambda c: c["tcp.SPEED"]["request"]["fields"][0].__setitem__("range", [0, {}]), None,
     "commands['tcp.SPEED'].request.fields[0].range[1]: expected a number, got an object of 0"),
])
def test_spec_diff_of_a_malicious_grammar_file_names_the_place(tmp_path, mutate, text, place):
    path = _grammar_file(tmp_path, mutate, text)
    for args in ((path, "manual"), ("manual", path)):
        r = run_cli(["spec", "diff", *args])
        assert_handled(r)
        assert r.rc == 2 and len(error_lines(r)) == 1, r.err
        assert place in r.err and str(path) in r.err, r.err


@pytest.mark.parametrize("toml,place", [
    ('[[approve]]\nchange = ["a"]\nwhy = "x"\n', "approve[0] (approval 1).change: names no change"),
    ('[[approve]]\nchange = "a"\nwhy = 5\n', "approve[0] (approval 1).why: expected a string"),
    ('approve = 5\n', "approve: expected [[approve]] tables"),
    ('approve = [1]\n', "approve[0] (approval 1): expected a table"),
    ("x = " + "9" * 5000 + "\n", "not valid TOML"),
    ("x = " + "[" * 100_000 + "\n", "not valid TOML"),
])
def test_spec_diff_of_a_malicious_approval_file_names_the_place(tmp_path, toml, place):
    approve = tmp_path / "ok.toml"
    approve.write_text(toml)
    r = run_cli(["spec", "diff", "manual", "2024-01-25", "--approve", approve])
    assert_handled(r)
    assert r.rc == 2 and len(error_lines(r)) == 1 and place in r.err, r.err


# --- 7. fuzz against a peer that accepts and closes, or loop:// -----------------------------------

@pytest.fixture
def hang_up_peer():
    """A TCP server that accepts every connection and closes it at once."""
    import socket
    import threading
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(16)
    stop = threading.Event()

    def serve():
        srv.settimeout(0.05)
        while not stop.is_set():
            try:
                c, _ = srv.accept()
            except OSError:
                continue
            c.close()
    t = threading.Thread(target=serve, daemon=True)
    t.start()
    yield srv.getsockname()
    stop.set()
    t.join(2)
    srv.close()


def test_fuzz_serial_url_to_a_peer_that_hangs_up_exits_2_in_one_line(hang_up_peer, tmp_path):
    host, port = hang_up_peer
    r = run_cli(["fuzz", "power", "--target", f"socket://{host}:{port}", "--cases", "5",
                 "--findings", tmp_path / "f"])
    assert_handled(r)
    assert r.rc == 2 and len(error_lines(r)) == 1 and "the link failed" in r.err, r.err


def test_fuzz_tcp_to_a_peer_that_hangs_up_ends_by_itself(hang_up_peer, tmp_path):
    host, port = hang_up_peer
    r = run_cli(["fuzz", "tcp", "--target", f"{host}:{port}", "--cases", "2", "--max-findings", "1",
                 "--findings", tmp_path / "f"], seconds=30)
    assert_handled(r)
    assert r.rc in (1, 2)


def test_fuzz_on_loop_url_reports_the_echo_and_replays_it(tmp_path):
    r = run_cli(["fuzz", "power", "--target", "loop://", "--cases", "3", "--max-findings", "1",
                 "--findings", tmp_path / "f"], seconds=30)
    assert_handled(r)
    assert r.rc == 1 and "malformed-answer" in r.out  # the port echoes what is sent
    finding = next((tmp_path / "f").iterdir())
    r = run_cli(["fuzz", "power", "--target", "loop://", "--replay", finding])
    assert_handled(r)
    assert r.rc == 1 and r.out.startswith("reproduced")


# --- 9. fuzz --replay of a finding with a pause of 1e9 s or NaN -----------------------------------

def _finding(tmp_path, pause, name="f.json"):
    import json
    path = tmp_path / name
    path.write_text(json.dumps({
        "rule": "no-answer", "board": "drive", "faults": [], "revision": "manual",
        "input": {"kind": "valid", "base": "CG", "notes": [],
                  "chunks": [{"hex": "02 43", "pause_s": pause}, {"hex": "47 03 07", "pause_s": 0}]}}))
    return path


@pytest.mark.parametrize("pause", [1e9, float("nan"), -1, "1", float("inf")])
def test_fuzz_replay_of_a_finding_with_an_absurd_pause_exits_2(tmp_path, pause):
    path = _finding(tmp_path, pause)
    for target in ("model", "reference"):
        r = run_cli(["fuzz", "drive", "--target", target, "--replay", path])
        assert_handled(r)
        assert r.rc == 2 and error_lines(r) == [
            f"error: {path}: not a finding file: input.chunks[0].pause_s: expected seconds from 0 "
            f"to 60, got {pause!r}"], r.err


def test_fuzz_replay_of_a_sane_finding_still_runs(tmp_path):
    r = run_cli(["fuzz", "drive", "--target", "model", "--replay", _finding(tmp_path, 0.001)])
    assert_handled(r)
    assert r.rc == 0 and r.out.startswith("not reproduced")  # a good board answers CG


def test_fuzz_replay_of_a_finding_naming_another_boards_command_exits_2(tmp_path):
    import json
    path = _finding(tmp_path, 0.0)
    data = json.loads(path.read_text())
    data["board"] = "power"
    path.write_text(json.dumps(data))
    r = run_cli(["fuzz", "power", "--target", "model", "--replay", path])
    assert_handled(r)
    assert r.rc == 2 and "unknown command 'CG'" in r.err


def test_encode_tcp_refuses_bytes_a_field_cannot_hold():
    for value in (b"\xff".decode("utf-8", "surrogateescape"), "a\nb", "a,b"):
        r = run_cli(["encode", "--board", "tcp", "MSV", value])
        assert_handled(r)
        assert r.rc == 2 and "cannot be in a TCP field" in r.err


@pytest.mark.parametrize("argv", [["encode", "--board", "tcp", "ZZZ"],
                                  ["decode", "--board", "tcp", "--revision", "bogus", "DS,2,1,STATUS,XX"],
                                  ["fuzz", "tcp", "--revision", "bogus", "--cases", "1"],
                                  ["check", "tcp", "--revision", "bogus"],
                                  ["serve", "tcp", "--revision", "bogus"]])
def test_what_the_tcp_grammar_refuses_is_exit_2(argv):
    r = run_cli(argv)
    assert_handled(r)
    assert r.rc == 2 and len(error_lines(r)) == 1
