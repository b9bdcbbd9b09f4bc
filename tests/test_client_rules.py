"""clientcheck's rules of use (conformance/client_rules.py, PROTOCOL.md §8): each fires on a
client that makes the mistake and stays silent on one that does not."""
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


def test_without_a_link_the_unread_rule_says_it_was_not_checked():
    c = run("drive", [req("drive", "AA"), req("drive", "AA")])
    assert c.violations == []
    assert any("reply-left-unread: not checked on this link" in n for n in c.notes())
    assert c.to_json()["not_checked"] and c.to_json()["checks"][1]["status"] == "not checked"


def test_one_request_on_a_pty_has_nothing_to_check_and_says_so_rightly():
    """The old note claimed the link could not show it; a pty can, there was just no request
    after an answer."""
    p = load_profile("default")
    checker = ClientChecker("drive", serial_grammar(p.revision, p), link_name="this pty")
    server = start_pty_board("drive", profile=p, observer=checker.observe, watch_link=True)
    port = serial.Serial(server.path, 115200, timeout=2)
    try:
        port.write(req("drive", "AA"))
        assert len(port.read(12)) == 12
    finally:
        port.close()
        server.shutdown()
        server.thread.join(2)
    checker.finish()
    assert checker.violations == [] and checker.to_json()["not_checked"] == []
    assert checker.notes() == ["reply-left-unread: nothing to check: no request followed an answer"]


def test_watching_the_pty_still_lets_the_board_see_the_client_reopen_it():
    """The counts take a fresh descriptor of the slave each time: a descriptor held open would
    hide the client's close, and `hang-after-garbage` would never end."""
    p = load_profile("default")
    checker = ClientChecker("drive", serial_grammar(p.revision, p), link_name="this pty")
    server = start_pty_board("drive", profile=p, observer=checker.observe, watch_link=True,
                             faults=["hang-after-garbage"])
    probe = req("drive", "AA")
    try:
        port = serial.Serial(server.path, 115200, timeout=0.3)
        port.write(probe[:1] + b"A" * 100)  # garbage: the board hangs
        port.write(probe)
        assert port.read(12) == b"" and server.model.hung
        port.close()
        for _ in range(500):  # the board sees the close (EIO on its master) within a loop or two
            if not server.model.hung:
                break
            server.stop.wait(0.01)
        assert not server.model.hung, "the board never saw the client close the port"
        port = serial.Serial(server.path, 115200, timeout=5)
        port.write(probe)
        assert len(port.read(12)) == 12
        port.close()
    finally:
        server.shutdown()
        server.thread.join(2)
