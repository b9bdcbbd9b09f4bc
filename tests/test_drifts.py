"""The drifts the one judge removed, each pinned: replay and the fuzz oracle read the same TCP
timeout; the pytest plugin and the CLI pick the same revision; a revision added later runs
every behavioural case."""
from __future__ import annotations

import json
import subprocess
import sys

from tetra_conformance.captures.replay import RULES, replay_file
from tetra_conformance.captures.writer import CaptureWriter
from tetra_conformance.conformance.cases_serial import behavioural_cases
from tetra_conformance.conformance.cases_tcp import tcp_cases
from tetra_conformance.conformance.pytest_plugin import _Target
from tetra_conformance.fuzz.inputs import FuzzInput
from tetra_conformance.fuzz.oracle import TcpOracle
from tetra_conformance.spec import load_profile, revisions
from tetra_conformance.spec.revisions import Revision
from tetra_conformance.spec.tcp_module import tcp_grammar


def _profile(tmp_path, text):
    p = tmp_path / "p.toml"
    p.write_text(text)
    return load_profile(p)


def test_replay_and_the_oracle_agree_on_a_5_ms_tcp_profile(tmp_path):
    profile = _profile(tmp_path, "[tcp]\nrequest_timeout_ms = 5\n")
    g = tcp_grammar()
    req, answer = g.encode_request("STATUS"), g.encode_response("STATUS", (100, 0, 0, 2, 0))
    # the oracle: an answer 20 ms after the request is late
    oracle = TcpOracle(g, profile)
    exps = oracle.expectations(FuzzInput("valid", ((req, 0.0),), "STATUS"))
    late_in_oracle = {p.rule for p in oracle.judge(exps, [(0.020, answer)], 0.0)}
    # replay: the same exchange in a capture
    path = tmp_path / "tcp.mcap"
    with CaptureWriter(path, board="tcp") as w:
        w.add("tcp/0", "client_to_module", req, 10**18)
        w.add("tcp/0", "module_to_client", answer, 10**18 + 20 * 10**6)
    late_in_replay = set(replay_file(path, profile).by_rule)
    assert "late-answer" in late_in_oracle
    assert late_in_replay == late_in_oracle == {"late-answer"}
    assert oracle.timeout == profile.timing("tcp").response_timeout == 0.005


class _Config:
    def __init__(self, **opts):
        self.opts = opts

    def getoption(self, name, default=None):
        return self.opts.get(name, default)


def test_the_plugin_and_the_cli_pick_the_same_tcp_revision(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('revision = "manual"\n[tcp]\nrevision = "2024-01-25"\n')
    plugin = _Target(_Config(**{"--tetra-board": "tcp", "--tetra-profile": str(path),
                                "--tetra-target": "reference", "--tetra-no-motion": False}))
    out = tmp_path / "r.json"
    r = subprocess.run([sys.executable, "-m", "tetra_conformance", "check", "tcp", "--profile", str(path),
                        "--case", "TCP-STATUS-001", "--json", str(out)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    cli = json.loads(out.read_text())["revision"]
    assert plugin.revision == cli == "2024-01-25"


def test_a_third_revision_runs_every_behavioural_case(monkeypatch):
    later = Revision("2099-01-01", "a revision added later", "test", revisions.LATEST)
    monkeypatch.setattr(revisions, "REVISIONS", revisions.REVISIONS + (later,))
    monkeypatch.setattr(revisions, "NAMES", revisions.NAMES + (later.name,))
    cases = behavioural_cases("power") + behavioural_cases("drive") + \
        [c for c in tcp_cases(tcp_grammar(), load_profile(None)) if c.command is None]
    assert cases
    missing = [c.id for c in cases if later.name not in c.revisions]
    assert not missing, f"skipped at {later.name}: {missing}"
    assert all("@" not in c.id for c in cases)


def test_replay_and_the_oracle_agree_on_a_request_paused_past_partial_request_ms(tmp_path):
    """A client that pauses 700 ms inside a request: the module closes the first part out with
    NAK after partial_request_ms (§8), then NAKs the rest. The oracle expects exactly that of
    a correct module; replay of the same bytes must find the module right too (it judged the
    joined request a STATUS, and the first NAK wrong, before it asked the same rule)."""
    from tetra_conformance.conformance.reference_impl.tcp_server import TcpRobot
    from tetra_conformance.spec import default_profile
    profile = default_profile()
    g = tcp_grammar()
    req = g.encode_request("STATUS")
    head, rest = req[:6], req[6:]
    robot = TcpRobot()
    nak_head, nak_rest = robot.handle(head, 0.0), robot.handle(rest, 0.0)
    oracle = TcpOracle(g, profile)
    inp = FuzzInput("split-pause", ((head, 0.7), (rest, 0.0)))
    exps = oracle.expectations(inp, [0.0, 0.7])
    in_oracle = {p.rule for p in oracle.judge(exps, [(0.55, nak_head), (0.75, nak_rest)], 0.0)}
    path = tmp_path / "paused.mcap"
    t0 = 10**18
    with CaptureWriter(path, board="tcp") as w:
        w.add("tcp/0", "client_to_module", head, t0)
        w.add("tcp/0", "module_to_client", nak_head, t0 + 550 * 10**6)
        w.add("tcp/0", "client_to_module", rest, t0 + 700 * 10**6)
        w.add("tcp/0", "module_to_client", nak_rest, t0 + 750 * 10**6)
    report = replay_file(path, profile)
    of_module = {v.rule for v in report.violations if v.direction == "module_to_client"}
    assert in_oracle == of_module == set(), (in_oracle, report.by_rule)
    # the client's side: its first part was dropped by the module, as the rule says
    dropped = [v for v in report.violations if "closes it out with NAK" in v.detail]
    assert len(dropped) == 1 and dropped[0].direction == "client_to_module"
    assert {v.rule for v in report.violations} <= set(RULES)   # what JUnit lists
