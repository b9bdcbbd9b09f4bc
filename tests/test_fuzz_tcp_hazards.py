"""The fuzz campaign against a module that dies, saturates or sits behind the safety filter:
a crash finding with the inputs before it, a target started with --target-cmd restarted until
every case ran, or a device campaign that ends with its summary (exit 1, never "cannot
connect"), saturation said and stopped on, inputs
withheld from hardware listed with their flag, and a replay command that runs as printed."""
import json
import shlex
import subprocess
import sys

from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                          capture_output=True, text=True, timeout=600, cwd=cwd)


def test_a_device_that_dies_gives_a_crash_finding_then_the_summary_and_exit_1(tmp_path):
    _, (host, port), stop = start_tcp_thread(faults=["null-param-crash"], quiet=True)
    try:
        r = cli("fuzz", "tcp", "--target", f"{host}:{port}", "--cases", 300, "--findings",
                tmp_path / "f", "--json", tmp_path / "s.json")
    finally:
        stop()
    assert r.returncode == 1, r.stdout + r.stderr
    assert "cannot connect" not in r.stdout + r.stderr
    assert "target-stopped" in r.stdout and "before it:" in r.stdout and "stopped: the target" in r.stdout
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["findings"][0]["rule"] == "target-stopped" and s["cases"] < 300
    # the safety filter's withheld inputs, with the flag that sends them
    assert s["withheld"] and "withheld from hardware" in r.stdout and "--allow-motion" in r.stdout


def test_a_started_target_that_crashes_is_restarted_every_case_runs_and_the_replay_reproduces_it(tmp_path):
    cmd = f"{sys.executable} -m tetra_conformance serve tcp --port {{port}} --fault null-param-crash"
    r = cli("fuzz", "tcp", "--target-cmd", cmd, "--cases", 25, "--findings", "found", "--json",
            "s.json", cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["cases"] == 25 and s["restarts"] >= 2 and not s["stopped"]   # every case ran
    [crash] = [f for f in s["findings"] if f["rule"] == "target-stopped"]   # one per crash site
    assert crash["count"] >= 2, crash
    assert crash["death"]["how"] == "crashed" and crash["death"]["signal"] == "SIGSEGV"
    assert crash["death"]["report"]["function"] == "_null_param_read"
    assert "crashed: SIGSEGV; Fatal Python error: Segmentation fault at tcp_server.py:" in r.stdout
    line = next(x.strip() for x in r.stdout.splitlines()
                if x.strip().startswith("replay:") and "target-stopped" in x)
    path = line.split("--replay", 1)[1].split()[0]
    assert path.startswith("found/tcp-target-stopped-")   # named by rule and shrunk input
    argv = shlex.split(line.split("replay:", 1)[1])
    assert argv[:2] == ["tetra-conform", "fuzz"] and argv[argv.index("--target-cmd") + 1] == cmd
    again = cli(*argv[1:], cwd=tmp_path)   # as printed, from where the campaign ran: a fresh start
    assert again.returncode == 1, again.stdout + again.stderr
    assert again.stdout.startswith("reproduced: target-stopped: after this input the target crashed: "
                                   "SIGSEGV"), again.stdout


def test_saturation_is_said_and_stops_the_campaign_when_asked(tmp_path):
    r = cli("fuzz", "power", "--target", "model", "--fault", "late-answer", "--cases", 2000,
            "--stop-on-saturation", "--findings", tmp_path / "f", "--json", tmp_path / "s.json")
    assert r.returncode == 1, r.stdout + r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["cases"] < 200 and s["stopped"].startswith("saturated")
    assert s["saturation"]["share"] >= 0.8
    assert "% of cases: answers arrive later than the 100 ms the profile allows — fix this first" in r.stdout


def _split_status_finding(path, pause):
    from tetra_conformance.spec.procedures import probe_request
    from tetra_conformance.spec.tcp_module import tcp_grammar
    code, raw = probe_request(tcp_grammar("2024-01-25"), "tcp")
    path.write_text(json.dumps({
        "rule": "wrong-answer", "board": "tcp", "faults": [], "revision": "2024-01-25",
        "input": {"kind": "split-pause", "base": code, "notes": [],
                  "chunks": [{"hex": raw[:6].hex(" "), "pause_s": pause}, {"hex": raw[6:].hex(" "), "pause_s": 0.0}]}}))
    return path


def test_a_request_paused_past_partial_request_ms_is_expected_closed_out_as_the_module_does(tmp_path):
    # a pause of 700 ms inside a request (a host that stalls stretches the generator's 20-300 ms
    # to that): the module closes the first part out with NAK (§8); the oracle must expect it,
    # or a correct module gets "expected a STATUS response, got NAK"
    r = cli("fuzz", "tcp", "--replay", _split_status_finding(tmp_path / "long.json", 0.7))
    assert r.returncode == 0 and r.stdout.startswith("not reproduced"), r.stdout + r.stderr


def test_the_oracle_closes_out_a_request_by_the_times_it_was_written():
    from tetra_conformance.fuzz.inputs import FuzzInput
    from tetra_conformance.fuzz.oracle import TcpOracle
    from tetra_conformance.spec import default_profile
    from tetra_conformance.spec.tcp_module import tcp_grammar
    oracle = TcpOracle(tcp_grammar("2024-01-25"), default_profile())
    inp = FuzzInput("split-pause", ((b"DS,2,1", 0.05), (b",STATUS,XX", 0.0)))
    assert [e.what for e in oracle.expectations(inp)] == ["framed"]
    assert [e.what for e in oracle.expectations(inp, [0.0, 0.05])] == ["framed"]
    stretched = oracle.expectations(inp, [0.0, 0.62])   # the host stalled in the pause
    assert [e.what for e in stretched] == ["nak", "nak"] and "partial_request_ms" in stretched[0].why
