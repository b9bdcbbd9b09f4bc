"""The reference TCP/IP module over real sockets on 127.0.0.1, and its grammar's properties."""
import socket
import subprocess
import sys
import time

import pytest
from hypothesis import given, settings, strategies as st

from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec import REV_240125
from tetra_conformance.spec.tcp_module import COMMANDS, tcp_grammar

G = tcp_grammar()


class Client:
    def __init__(self, addr):
        self.s = socket.create_connection(addr, timeout=3)
        self.buf = b""

    def send(self, data: bytes):
        self.s.sendall(data)

    def read_message(self) -> bytes:
        while True:
            end = self.buf.find(b",XX")
            if end >= 0:
                msg, self.buf = self.buf[:end + 3], self.buf[end + 3:]
                return msg
            if self.buf.strip() in (b"NAK",) or self.buf.endswith(b" MAPPING / NAV MODE EXIT "):
                msg, self.buf = self.buf, b""
                return msg
            chunk = self.s.recv(4096)
            if not chunk:
                return self.buf
            self.buf += chunk

    def ask(self, text):
        self.send(text.encode() if isinstance(text, str) else text)
        return self.read_message()

    def close(self):
        self.s.close()


@pytest.fixture
def module(tmp_path):
    server, addr, stop = start_tcp_thread(revision=REV_240125, state_dir=tmp_path)
    clients = []

    def connect():
        c = Client(addr)
        clients.append(c)
        return c
    yield connect
    for c in clients:
        c.close()
    stop()


def test_every_tcp_example_gets_its_documented_answer(vectors, module):
    c = module()
    items = vectors["tcp"]
    for req, resp in zip(items[::2], items[1::2]):
        assert c.ask(req["text"]) == resp["text"].encode(), req["name"]


def test_a_request_split_byte_by_byte_works(module):
    c = module()
    for b in b"DS,2,1,STATUS,XX":
        c.send(bytes([b]))
        time.sleep(0.001)
    assert c.read_message().startswith(b"DS,6,STATUS,")


def test_ten_requests_in_one_write_all_answered(module):
    c = module()
    c.send(b"DS,2,1,STATUS,XX" * 10)
    for _ in range(10):
        assert c.read_message().startswith(b"DS,6,STATUS,")


def test_maps_survive_a_restart_and_path_like_names_are_refused(tmp_path):
    server, addr, stop = start_tcp_thread(revision=REV_240125, state_dir=tmp_path)
    c = Client(addr)
    c.send(b"DS,3,2,MSV,lab,XX")
    assert c.ask("DS,2,1,MAPLIST,XX") == b"DS,2,MAPLIST,lab,XX"
    for bad in ("../evil", "a/b", "..", "x" * 65, "a\\b"):
        assert c.ask(f"DS,3,2,MSV,{bad},XX") == b"NAK", bad
    c.close()
    stop()
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["lab.map"]
    server, addr, stop = start_tcp_thread(revision=REV_240125, state_dir=tmp_path)
    c = Client(addr)
    assert c.ask("DS,2,1,MAPLIST,XX") == b"DS,2,MAPLIST,lab,XX"
    assert c.ask("DS,3,2,MDL,lab,XX") == b"DS,2,MDL,lab,XX"
    assert c.ask("DS,2,1,MAPLIST,XX") == b"DS,1,MAPLIST,XX"
    c.close()
    stop()


def test_bad_markers_get_nak_and_kill_answers_unframed_text(module):
    c = module()
    assert c.ask("XS,2,1,STATUS,XX") == b"NAK"
    assert c.ask("DS,2,2,KILL,XX") == b" MAPPING / NAV MODE EXIT "


def test_navigation_walks_through_goal_status(tmp_path):
    from tetra_conformance.conformance.reference_impl.tcp_robot import TcpRobot
    r = TcpRobot(REV_240125, tmp_path, now=0.0)
    assert r.handle(b"DS,3,2,SPEED,1.0,XX", 0.0) == b"DS,2,SPEED,1.000,XX"
    r.handle(b"DS,8,2,GO2,2.0,0.0,0.0,0.0,0.0,1.0,XX", 0.0)
    assert r.handle(b"DS,2,1,STATUS,XX", 1.0).endswith(b",1,XX")  # ACTIVE
    assert G.decode(r.handle(b"DS,2,1,AMCL,XX", 1.0)).fields["pos_x"] == pytest.approx(1.0)
    assert r.handle(b"DS,2,1,STATUS,XX", 2.5).endswith(b",3,XX")  # SUCCEEDED
    r.handle(b"DS,8,2,GO2,5.0,0.0,0.0,0.0,0.0,1.0,XX", 3.0)
    r.handle(b"DS,2,2,GOCXL,XX", 4.0)
    assert r.handle(b"DS,2,1,STATUS,XX", 5.0).endswith(b",2,XX")  # PREEMPTED
    r.handle(b"DS,4,2,MM,0.5,-1.0,XX", 5.0)
    x0 = G.decode(r.handle(b"DS,2,1,AMCL,XX", 5.0)).fields["pos_x"]
    x1 = G.decode(r.handle(b"DS,2,1,AMCL,XX", 10.0)).fields["pos_x"]
    assert x1 == pytest.approx(x0 - 1.0)


def test_revision_matters(module):
    server, addr, stop = start_tcp_thread(revision="manual")
    c = Client(addr)
    assert c.ask("DS,3,2,LDL,home,XX") == b"NAK"
    c.close()
    stop()
    assert module().ask("DS,3,2,LDL,home,XX") == b"DS,2,LDL,home,XX"


def test_a_long_request_drops_only_that_client(module):
    bad, good = module(), module()
    bad.send(b"DS," + b"9" * 5000)
    assert bad.read_message() == b""  # closed
    assert good.ask("DS,2,1,STATUS,XX").startswith(b"DS,6,STATUS")


def test_a_silent_client_is_dropped_after_the_idle_timeout_and_the_server_serves_on(tmp_path):
    # The idle timeout is the server's asyncio timer: a short one, not a sleep in the test.
    server, addr, stop = start_tcp_thread(revision=REV_240125, state_dir=tmp_path, idle_timeout=0.2)
    try:
        silent = Client(addr)
        silent.s.settimeout(5)
        assert silent.s.recv(16) == b""  # closed by the server, not by our timeout
        assert Client(addr).ask("DS,2,1,STATUS,XX").startswith(b"DS,6,STATUS")
    finally:
        stop()


NAME_CHARS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-"


def _values(spec):
    out = []
    for f in spec:
        if f.repeat:
            return st.lists(st.text(NAME_CHARS[:-1], min_size=1, max_size=12), max_size=4).map(
                lambda names, head=tuple(out): head + tuple(names))
        if f.values:
            out.append(st.sampled_from([v for v, _ in f.values]))
        elif f.type == "name":
            out.append(st.text(NAME_CHARS, min_size=1, max_size=20))
        elif f.type == "int":
            out.append(st.integers(int(f.lo if f.lo is not None else -1000),
                                   int(f.hi if f.hi is not None else 1000)))
        else:
            lo = f.lo if f.lo is not None else -1000.0
            hi = f.hi if f.hi is not None else 1000.0
            out.append(st.floats(lo, hi).map(lambda v: round(v, 3)))
    return st.tuples(*out)


@given(st.sampled_from([c for c in COMMANDS if REV_240125 in c.revisions]), st.data())
def test_every_request_and_response_round_trips(cmd, data):
    g = tcp_grammar(REV_240125)
    params = data.draw(_values(cmd.params))
    req = g.encode_request(cmd.code, [f"{p:.3f}" if isinstance(p, float) else p for p in params])
    d = g.decode(req)
    assert d.kind == "request" and d.command == cmd.code and not d.errors, d.errors
    if cmd.answers == "framed":
        spec = cmd.data_for(params)
        values = data.draw(_values(spec))
        resp = g.encode_response(cmd.code, values, params)
        r = g.decode(resp)
        assert r.kind == "response" and not r.errors, (resp, r.errors)
        assert tuple(round(v, 3) if isinstance(v, float) else v for v in r.values) == \
            tuple(round(v, 3) if isinstance(v, float) else v for v in values)


@settings(max_examples=40)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_never_take_the_server_down_for_others(junk):
    global _shared
    if "_shared" not in globals():
        _shared = start_tcp_thread(revision=REV_240125)
    _, addr, _ = _shared
    bad = Client(addr)
    try:
        bad.send(junk + b",XX")
    finally:
        bad.close()
    good = Client(addr)
    assert good.ask("DS,2,1,STATUS,XX").startswith(b"DS,6,STATUS,")
    good.close()


def test_serve_tcp_prints_listening_and_exits_on_sigterm(tmp_path):
    import signal
    p = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "tcp", "--port", "0",
                          "--state", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.PIPE, text=True)
    try:
        line = p.stdout.readline().strip()
        assert line.startswith("listening on 127.0.0.1:")
        port = int(line.rsplit(":", 1)[1])
        c = Client(("127.0.0.1", port))
        assert c.ask("DS,2,1,STATUS,XX") == b"DS,6,STATUS,100,0,0,2,0,XX"
        p.stdin.write("estop on\n")
        p.stdin.flush()
        assert "E-stop engaged" in p.stderr.readline()
        assert c.ask("DS,2,1,STATUS,XX") == b"DS,6,STATUS,100,1,0,2,0,XX"
        c.close()
        p.send_signal(signal.SIGTERM)
        assert p.wait(5) == 0
    finally:
        if p.poll() is None:
            p.kill()


def _len(c):
    return G.decode(c.ask("DS,2,1,STATUS,XX")).errors != ()


def _no_nak(c):
    c.send(b"XS,2,1,STATUS,XX")
    c.s.settimeout(0.3)
    return _timed_out(c)


def _split(c):
    c.send(b"DS,2,1,STATUS,XX")
    return len(c.s.recv(100)) < 20


def _drop(c):
    c.send(b"DS,2,1,STATUS,XX" * 3)
    c.s.settimeout(0.5)
    return _count(c) < 3


def _one_read(c):
    c.send(b"DS,2,1,STATUS,XX" * 2)
    c.s.settimeout(0.5)
    return _count(c) < 2


def _long(c):
    c.s.settimeout(0.5)
    try:
        return c.ask("DS,3,2,MSV," + "m" * 40 + ",XX") == b""
    except socket.timeout:
        return False


TCP_PROBES = {"len-off-by-one": _len, "no-nak": _no_nak, "split-answer": _split,
              "drop-answer": _drop, "one-read-one-request": _one_read, "long-field-crash": _long}


def _timed_out(c):
    try:
        return c.s.recv(10) == b""
    except socket.timeout:
        return True


def _count(c):
    n = 0
    try:
        while n < 3:
            c.read_message()
            n += 1
    except socket.timeout:
        pass
    return n


@pytest.mark.parametrize("fault", sorted(TCP_PROBES))
def test_tcp_fault_misbehaves_and_only_then(fault):
    for faults, expect in (([fault], True), ([], False)):
        _, addr, stop = start_tcp_thread(revision=REV_240125, faults=faults)
        c = Client(addr)
        try:
            got = TCP_PROBES[fault](c)
            assert got is expect
        finally:
            c.close()
            stop()


# The manual's charts (docs/manual-ocr.txt, "2-1 Request Chart" and "2-2 Response Chart"): the
# LEN of each request and of each answer. The grammar is checked against the source here, so a
# field the grammar invents (GO1's goal_pos_z once) fails.
REQUEST_CHART_LEN = {"ODOM": 3, "AMCL": 2, "STATUS": 2, "MAPLIST": 2, "LOCLIST": 2, "DATA": 2, "DOC": 4,
                     "SLAM": 2, "MSV": 3, "KILL": 2, "NAV": 3, "GO2": 8, "GO1": 3, "GOCXL": 2, "LSV": 3,
                     "SPEED": 3, "OUT": 10, "SOUT": 4, "GPIO": 2}
RESPONSE_CHART_LEN = {("ODOM", "1"): 8, ("ODOM", "2"): 3, "AMCL": 7, "STATUS": 6, "DATA": 12, "NAV": 1,
                      "GO2": 1, "GO1": 7, "GOCXL": 1, "LSV": 2, "SPEED": 2, "OUT": 1, "GPIO": 17}


@pytest.mark.parametrize("revision", ["manual", REV_240125])
def test_every_request_and_response_has_the_field_count_of_the_manuals_charts(revision):
    g = tcp_grammar(revision)
    for code, want in REQUEST_CHART_LEN.items():
        assert 2 + len(g.lookup(code).params) == want, code
    for key, want in RESPONSE_CHART_LEN.items():
        code, param = key if isinstance(key, tuple) else (key, None)
        cmd = g.lookup(code)
        assert cmd.answers == "framed", code
        assert 1 + len(cmd.data_for([param] if param else [])) == want, key
    assert [f.name for f in g.lookup("GO1").data] == ["goal_pos_x", "goal_pos_y", "goal_quat_x",
                                                      "goal_quat_y", "goal_quat_z", "goal_quat_w"]


def test_the_reference_answers_go1_with_six_values(module):
    c = module()
    assert c.ask("DS,3,2,LSV,dock,XX") == b"DS,2,LSV,dock,XX"
    answer = c.ask("DS,3,2,GO1,dock,XX")
    d = tcp_grammar(REV_240125).decode(answer)
    assert answer.startswith(b"DS,7,GO1,") and len(d.values) == 6 and not d.errors, answer
