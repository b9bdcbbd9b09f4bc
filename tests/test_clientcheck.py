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
    ("lrc", "bad-lrc", "02 43 47 03 08"), ("range", "out-of-range", "02 42 45 33 30 30 30"),
    ("unknown", "unknown-command", "02 5a 5a"), ("syntax", "malformed", "02 42 45 31 78"),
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


def test_a_client_that_exits_3_before_sending_anything_fails(tmp_path):
    import json
    import xml.etree.ElementTree as ET
    report, junit = tmp_path / "c.json", tmp_path / "c.xml"
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "clientcheck", "drive",
                        "--json", str(report), "--junit", str(junit), "--",
                        sys.executable, "-c", "raise SystemExit(3)"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stdout + r.stderr
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("FAIL:") and "exited 3" in last and "no frame" in last
    rules = {f["rule"] for f in json.loads(report.read_text())["client_failures"]}
    assert rules == {"client-exit", "no-frame"}
    failed = [c.get("name") for c in ET.parse(junit).iter("testcase") if c.find("failure") is not None]
    assert failed == ["client run"]


def test_a_client_that_hangs_is_stopped_and_fails(tmp_path):
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "clientcheck", "drive",
                        "--timeout", "0.5", "--", sys.executable, "-c", "import time; time.sleep(30)"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "ran longer than 0.5 s" in r.stdout.splitlines()[-1], r.stdout + r.stderr


def test_violations_carry_level_and_fix(tmp_path):
    import json
    import xml.etree.ElementTree as ET
    report, junit = tmp_path / "c.json", tmp_path / "c.xml"
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "clientcheck", "drive",
                        "--json", str(report), "--junit", str(junit), "--",
                        sys.executable, CLIENT, "{port}", "no-mode"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    assert "fix: send CZ11 before BE" in r.stdout
    last = r.stdout.strip().splitlines()[-1]  # what failed, not "FAIL: client exited 0"
    assert last.startswith("FAIL: the client's frames broke 1 rule(s): velocity-before-mode x1 ("), last
    assert "; the client process itself exited 0," in last, last
    v = json.loads(report.read_text())["violations"][0]
    assert (v["rule"], v["level"], v["fix"]) == ("velocity-before-mode", "MUST", "send CZ11 before BE or BV")
    assert {"t", "frame", "detail"} <= set(v)
    assert v["observed"]["how"] == "order"
    failed = [c.get("name") for c in ET.parse(junit).iter("testcase") if c.find("failure") is not None]
    assert failed == ["velocity-before-mode"]


@pytest.mark.parametrize("frame", ["02 43 47 03 08", "02 42 45 33 30 30 30 3b 30 03 3d", "02 5a 5a 03 03",
                                   "02 42 45 31 78 3b 30 03 0e", "ff 00 02 43 47 03 07"])
def test_clientcheck_and_replay_name_the_same_bytes_alike(frame):
    from tetra_conformance.captures.replay import SerialReplay
    from tetra_conformance.conformance.clientcheck import ClientChecker
    from tetra_conformance.spec import default_profile, serial_grammar
    g = serial_grammar("manual", default_profile())
    raw = bytes.fromhex(frame)
    cc = ClientChecker("drive", g)
    cc.observe(0.0, "rx", raw)
    rp = SerialReplay("drive", "drive", g, 0.1, [0.0])
    rp.feed(0.0, "host_to_board", raw)
    rp.end(0.001)
    replay_rules = {str(v.rule) for v in rp.ctx.violations} - {"unanswered"}
    assert {str(v.rule) for v in cc.violations} == replay_rules and replay_rules
