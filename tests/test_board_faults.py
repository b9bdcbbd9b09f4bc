"""Every serial fault: the board misbehaves as described with it, and only with it."""
import json
import os
import signal
import subprocess
import sys

import pytest
import serial

from boards import G, Sim
from tetra_conformance.conformance.reference_impl.faults import FAULTS, faults_for

SERIAL_FAULTS = sorted({f.name for b in ("power", "drive") for f in faults_for(b)})


def behaviour(fault, board):
    """Run the probe for `fault`; True when the board shows the faulty behaviour."""
    s = Sim(board, faults=[fault] if fault else [])
    read = "AA" if board == "drive" else "PI"
    if fault == "lrc-wrong-bytes":
        return not s.send(read).lrc_ok
    return PROBES[fault](s, board, read)


def _range(s, board, read):
    code, vals = ("XB", (5, 5000)) if board == "drive" else ("PE", (200,))
    return s.send(code, *vals).flag == 0x30


def _malformed(s, board, read):
    return s.raw(bytes.fromhex("02 43 47 03 08") if board == "drive" else bytes.fromhex("02 50 49 03 00")) \
        == bytes.fromhex("02 30 03 33")


def _unknown(s, board, read):
    return s.raw(b"\x02ZZ\x03\x03") == b""


def _late(s, board, read):
    s.model.receive(G.encode_request(read), s.clock())
    return s.model.poll(s.clock() + s.model.timeout) == b""


def _split(s, board, read):
    s.model.receive(G.encode_request(read), s.clock())
    first = s.model.poll(s.clock())
    return 0 < len(first) < 6


def _num(s, board, read):
    if board == "drive":
        s = Sim("power", faults=list(s.model.faults))
    d = s.send("PI", wait=0.5)
    return d is None or any("NUM" in e for e in d.errors)


def _stray(s, board, read):
    return s.raw(G.encode_request(read)).startswith(b"\xff\x00")


def _hang(s, board, read):
    s.raw(b"\x02" + b"A" * 100, wait=0.1)
    s.tick(0.2)
    hung = s.send(read) is None
    s.model.reopen(s.clock())
    return hung and s.send(read) is not None


def _reboot(s, board, read):
    """Silent for 1.5 s after garbage (no reopen needed), then as at power on."""
    if board == "drive":
        s.send("DB", 1, 1)
    s.raw(b"\x02" + b"A" * 100, wait=0.1)
    s.tick(1.0)
    silent = s.send(read) is None
    s.tick(0.5)
    back = s.send(read) is not None
    return silent and back and (board != "drive" or s.model.servo == [False, False])


def _watchdog(s, board, read):
    s.send("CZ", 1, 1), s.send("DB", 1, 1), s.send("BE", 100, 100)
    s.tick(5)
    return s.model.moving()


PROBES = {"no-range-checks": _range, "malformed-0x30": _malformed, "unknown-silent": _unknown,
          "late-answer": _late, "split-answer": _split, "num-mismatch": _num,
          "stray-prefix": _stray, "hang-after-garbage": _hang, "reboot-after-garbage": _reboot,
          "watchdog-never-fires": _watchdog}


@pytest.mark.parametrize("fault", SERIAL_FAULTS)
def test_fault_misbehaves_as_described_and_only_then(fault):
    boards = [f.boards for f in FAULTS if f.name == fault][0]
    for board in (b for b in boards if b != "tcp"):
        assert behaviour(fault, board), f"{fault} on {board}: no misbehaviour"
        s = Sim(board)
        read = "AA" if board == "drive" else "PI"
        if fault == "lrc-wrong-bytes":
            assert s.send(read).lrc_ok
        else:
            assert not PROBES[fault](s, board, read), f"{fault}: the clean {board} board does it too"


def test_faults_json_lists_every_fault_with_its_boards():
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "faults", "--json"],
                       capture_output=True, text=True)
    rows = json.loads(r.stdout)
    assert {x["name"] for x in rows} == {f.name for f in FAULTS}
    assert all(set(x["boards"]) <= {"power", "drive", "tcp"} and x["description"] for x in rows)
    assert {"tcp"} <= {b for x in rows for b in x["boards"]}


def test_unknown_fault_is_refused():
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "serve", "drive", "--fault", "nope"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "unknown fault 'nope'" in r.stderr


def test_serve_prints_the_pty_first_takes_events_and_exits_on_sigterm():
    p = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "drive", "--pty"],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    try:
        path = p.stdout.readline().strip()
        assert path.startswith("/dev/")
        port = serial.Serial(path, 115200, timeout=2)
        port.write(G.encode_request("AA"))
        assert G.decode(port.read(12), "drive", "AA").fields["estop"] == 0
        p.stdin.write("estop on\n")
        p.stdin.flush()
        assert "E-stop engaged" in p.stderr.readline()
        port.write(G.encode_request("AA"))
        assert G.decode(port.read(12), "drive", "AA").fields["estop"] == 1
        port.close()
        p.send_signal(signal.SIGTERM)
        assert p.wait(5) == 0
    finally:
        if p.poll() is None:
            p.kill()
