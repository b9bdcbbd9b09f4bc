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
