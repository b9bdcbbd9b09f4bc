"""The fuzz campaign against a module that dies, saturates or sits behind the safety filter:
a crash finding with the inputs before it, a restarted reference or a device campaign that ends
with its summary (exit 1, never "cannot connect"), saturation said and stopped on, inputs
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


def test_a_crash_of_the_reference_is_a_finding_the_campaign_restarts_and_the_replay_runs_as_printed(tmp_path):
    r = cli("fuzz", "tcp", "--fault", "null-param-crash", "--cases", 120, "--max-findings", 1,
            "--findings", "found", cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "target-stopped" in r.stdout
    line = next(x.strip() for x in r.stdout.splitlines() if x.strip().startswith("replay:"))
    path = line.split("--replay", 1)[1].strip()
    assert path.startswith("found/tcp-target-stopped-")   # named by rule and shrunk input
    argv = shlex.split(line.split("replay:", 1)[1])
    assert argv[:2] == ["tetra-conform", "fuzz"]
    again = cli(*argv[1:], cwd=tmp_path)   # as printed, from where the campaign ran
    assert again.returncode == 1 and again.stdout.startswith("reproduced: target-stopped"), again.stdout


def test_saturation_is_said_and_stops_the_campaign_when_asked(tmp_path):
    r = cli("fuzz", "power", "--target", "model", "--fault", "late-answer", "--cases", 2000,
            "--stop-on-saturation", "--findings", tmp_path / "f", "--json", tmp_path / "s.json")
    assert r.returncode == 1, r.stdout + r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["cases"] < 200 and s["stopped"].startswith("saturated")
    assert s["saturation"]["share"] >= 0.8
    assert "% of cases: answers arrive later than the 100 ms the profile allows — fix this first" in r.stdout
