"""`clientcheck` passes a well-behaved client and fails one that breaks each rule, naming the
frame and the rule."""
import subprocess
import sys
from pathlib import Path

import pytest

CLIENT = str(Path(__file__).resolve().parent.parent / "examples" / "good_client.py")


def clientcheck(board, *argv):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", "clientcheck", board, "--",
                           *argv], capture_output=True, text=True, timeout=120)


def test_well_behaved_client_passes():
    r = clientcheck("drive", sys.executable, CLIENT, "{port}")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "0 violation(s)" in r.stdout


@pytest.mark.parametrize("bad,rule,frame", [
    ("lrc", "grammar", "02 43 47 03 08"), ("range", "grammar", "02 42 45 33 30 30 30"),
    ("unknown", "unknown-command", "02 5a 5a"), ("syntax", "grammar", "02 42 45 31 78"),
    ("no-mode", "velocity-before-mode", "02 42 45 31 30 30"),
    ("burst", "one-request-at-a-time", "02 41 41 03 03"),
])
def test_each_broken_rule_is_named_with_its_frame(bad, rule, frame):
    r = clientcheck("drive", sys.executable, CLIENT, "{port}", bad)
    assert r.returncode == 1, r.stdout + r.stderr
    line = next(l for l in r.stdout.splitlines() if rule in l)
    assert frame in line


def test_pw_without_pf_on_the_power_board(tmp_path):
    script = tmp_path / "pw.py"
    script.write_text(
        "import sys, serial\nfrom tetra_conformance.spec import serial_grammar\ng = serial_grammar()\n"
        "p = serial.Serial(sys.argv[1], 115200, timeout=1)\n"
        "p.write(g.encode_request('PW', [24, 280])); p.read(4)\n"
        "p.close()\n")
    r = clientcheck("power", sys.executable, str(script), "{port}")
    assert r.returncode == 1 and "pw-without-pf" in r.stdout
    script.write_text(script.read_text().replace("p.close()", "p.write(g.encode_request('PF')); p.read(4)\np.close()"))
    assert clientcheck("power", sys.executable, str(script), "{port}").returncode == 0


def test_serve_strict_writes_a_report(tmp_path):
    import json
    import signal
    import serial
    from tetra_conformance.spec import serial_grammar
    report = tmp_path / "client.json"
    p = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "drive", "--pty", "--strict",
                          "--report", str(report)], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL,
                         text=True)
    port = serial.Serial(p.stdout.readline().strip(), 115200, timeout=1)
    port.write(b"\x02CG\x03\x08")
    port.read(4)
    port.close()
    p.send_signal(signal.SIGTERM)
    assert p.wait(5) == 1
    data = json.loads(report.read_text())
    assert data["violations"][0]["frame"] == "02 43 47 03 08"
