"""clientcheck's rules of use (conformance/client_rules.py, PROTOCOL.md §8): each fires on a
client that makes the mistake and stays silent on one that does not."""
import time

import pytest
import serial

from tetra_conformance.conformance.clientcheck import ClientChecker
from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
from tetra_conformance.spec import load_profile, serial_grammar
from tetra_conformance.spec.framing import frame_request_fast


def run(board, frames, profile="default"):
    """Feed a client's requests to a checker, each answered (no unread probe: sans-I/O)."""
    p = load_profile(profile)
    c = ClientChecker(board, serial_grammar(p.revision, p))
    for i, raw in enumerate(frames):
        c.observe(float(i), "rx", raw)
        c.observe(i + 0.5, "tx", b"\x02\x30\x03\x33")
    c.finish()
    return c


def req(board, code, *values, profile="default"):
    p = load_profile(profile)
    return serial_grammar(p.revision, p).encode_request(code, list(values), board)


def rules(c):
    return [v.rule for v in c.violations]


def test_cx_after_db11_fires_and_cx_before_db11_does_not():
    bad = run("drive", [req("drive", "CZ", 1, 1), req("drive", "DB", 1, 1), req("drive", "CX", 0, 0, 0)])
    assert rules(bad) == ["servo-off-command-while-servo-on"]
    v = bad.violations[0]
    assert v.level == "MUST" and "after DB11" in v.detail and "odometry reset silently fails" in v.detail
    good = run("drive", [req("drive", "CX", 0, 0, 0), req("drive", "DB", 1, 1), req("drive", "DB", 0, 0),
                         req("drive", "XD")])
    assert good.violations == []


def test_xd_while_servo_on_fires():
    c = run("drive", [req("drive", "DB", 1, 0), req("drive", "XD")])
    assert rules(c) == ["servo-off-command-while-servo-on"] and "not saved" in c.violations[0].detail


def test_a_mask_sent_as_one_byte():
    colon = frame_request_fast(b"PO:")  # mask 10 as the vendor's power driver sends it
    c = run("power", [colon])
    assert rules(c) == ["mask-encoding"]  # once: the rule explains the grammar's rejection
    assert "looks like one byte value+'0' (mask 10 sent as ':')" in c.violations[0].detail
    assert run("power", [colon], profile="vendor-host").violations == []  # that profile parses it
    assert run("power", [req("power", "PO", 10), req("power", "PE", 5)]).violations == []
    # and the other way round: decimal digits where the profile reads one byte
    c = run("power", [req("power", "PE", 63)], profile="vendor-host")
    assert rules(c) == ["mask-encoding"] and "looks like decimal digits" in c.violations[0].detail


def test_unknown_command_names_the_nearest_known_one():
    co = frame_request_fast(b"CO" + bytes(12))  # a field client's odometry reset
    c = run("drive", [co])
    assert rules(c) == ["unknown-command"]
    assert "did you mean CX (Set coordinates)?" in c.violations[0].detail
    cr = run("drive", [frame_request_fast(b"CR\x06")]).violations[0].detail
    assert "CR is a power board command" in cr
    assert run("drive", [req("drive", "CG"), req("drive", "AA")]).violations == []


def test_a_command_the_profile_does_not_answer_names_the_setting():
    c = run("drive", [frame_request_fast(b"PE255")], profile="manual")
    assert rules(c) == ["unknown-command"] and "drive.pe_command = 'answered'" in c.violations[0].detail
    assert run("drive", [frame_request_fast(b"PE255")]).violations == []


def test_without_a_probe_the_unread_rule_says_it_was_not_checked():
    c = run("drive", [req("drive", "AA"), req("drive", "AA")])
    assert c.violations == [] and any("reply-left-unread: not checked" in n for n in c.notes())


def _pty_client(reads_lrc):
    p = load_profile("default")
    checker = ClientChecker("drive", serial_grammar(p.revision, p))
    server = start_pty_board("drive", profile=p, observer=checker.observe)
    assert server.watch_unread()
    checker.rules.unread_probe = server.unread_by_host
    port = serial.Serial(server.path, 115200, timeout=2)
    try:
        g = serial_grammar(p.revision, p)
        for code, vals in (("CZ", (1, 1)), ("DB", (1, 1))):
            port.write(g.encode_request(code, vals, "drive"))
            assert port.read(4) == b"\x02\x30\x03\x33"
        for _ in range(2):
            port.write(g.encode_request("BV", (0, 0), "drive"))
            got = port.read(16 if reads_lrc else 15)  # the vendor's reader stops at the ETX
            assert len(got) >= 15
            time.sleep(0.06)  # the vendor's loop runs on; its next request comes a while later
        port.write(g.encode_request("AA", (), "drive"))
        port.read(64)
    finally:
        port.close()
        server.shutdown()
    checker.finish()
    return checker


def test_a_reply_left_unread_on_a_pty():
    bad = _pty_client(reads_lrc=False)
    unread = [v for v in bad.violations if v.rule == "reply-left-unread"]
    assert unread and "1 byte(s) of the answer to BV were still unread" in unread[0].detail
    assert "never read the LRC" in unread[0].detail
    good = _pty_client(reads_lrc=True)
    assert good.violations == [] and good.notes() == []
