"""clientcheck without false alarms, as an integrator runs it: every correct host program of
the corpus (tests/hosts/, whatever its reading style) gets no violation under `clientcheck`
and under `serve --strict --report`, on drive, power and the TCP module; every buggy host is
flagged on the rule it breaks, on every run.

By default each host runs once (the suite's own workers load the machine). The long mode,
CLIENTCHECK_RUNS=N, runs each N times with two CPU-bound processes beside them;
bench/clientcheck_corpus.py prints the counts per style (30 runs: the issue's figure).
"""
from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tetra_conformance.spec import serial_grammar

sys.path.insert(0, str(Path(__file__).resolve().parent / "hosts"))

from corpus import (BUGGY, CORRECT, TOOL, c_host, clientcheck, cpu_load, runs_wanted,  # noqa: E402
                    serve_strict)

RUNS = runs_wanted()
LONG = RUNS > 1
ALL_CORRECT = [(s, b) for s, boards in CORRECT.items() for b in boards]
# by default: every style on the drive board, two on the power board, the TCP client; under
# serve --strict (the same ClientChecker) one per board and two buggy hosts
CORRECT_CASES = ALL_CORRECT if LONG else [
    (s, b) for s, b in ALL_CORRECT if b != "power" or s in ("byte_by_byte", "termios_c")]
SERVE_CASES = ALL_CORRECT if LONG else [("send_sleep_read", "drive"), ("read_timeout", "power"),
                                         ("tcp_pieces", "tcp")]
SERVE_BUGGY = sorted(BUGGY) if LONG else ["buggy_no_lrc", "buggy_sends_early"]


@pytest.fixture(scope="module")
def load():
    """Two CPU-bound processes in the long mode, none by default."""
    if LONG:
        with cpu_load(2) as procs:
            yield procs
    else:
        yield []


def _needs(style):
    if style == "termios_c" and c_host() is None:
        pytest.skip("no C compiler (gcc or cc) to build tests/hosts/termios_host.c")


@pytest.mark.parametrize("style,board", CORRECT_CASES)
def test_a_correct_host_is_never_flagged(style, board, load, tmp_path):
    _needs(style)
    for i in range(RUNS):
        r = clientcheck(style, board, tmp_path)
        assert r.rc == 0 and r.rules == [], f"run {i + 1}: {r.output}"
        assert r.report["client"]["exit"] == 0
        if board != "tcp":  # on a pty the rule was checked, not skipped
            assert r.unread_status() == "checked", r.report["checks"]


@pytest.mark.parametrize("host", sorted(BUGGY))
def test_a_buggy_host_is_flagged_every_run(host, load, tmp_path):
    board, rule = BUGGY[host]
    for i in range(RUNS):
        r = clientcheck(host, board, tmp_path)
        assert r.rc == 1 and rule in r.rules, f"run {i + 1}: {r.output}"
        v = next(v for v in r.report["violations"] if v["rule"] == rule)
        assert v["observed"]["how"] and v["observed"]["detail"]  # says how it was seen


@pytest.mark.parametrize("style,board", SERVE_CASES)
def test_serve_strict_passes_a_correct_host(style, board, load, tmp_path):
    _needs(style)
    for i in range(RUNS):
        r = serve_strict(style, board, tmp_path)
        assert r.rc == 0 and r.report.get("violations") == [], f"run {i + 1}: {r.output}"


@pytest.mark.parametrize("host", SERVE_BUGGY)
def test_serve_strict_flags_a_buggy_host(host, load, tmp_path):
    board, rule = BUGGY[host]
    for i in range(RUNS):
        r = serve_strict(host, board, tmp_path)
        assert rule in r.rules, f"run {i + 1}: {r.output}"


def test_serve_strict_on_a_pyserial_url_says_the_rule_was_not_checked(tmp_path):
    """Where the board's end cannot count the client's queue (a serial device, socket://),
    the report says the rule was not checked on this link, and guesses nothing."""
    report = tmp_path / "r.json"
    listener = socket.create_server(("127.0.0.1", 0))
    url = "socket://127.0.0.1:%d" % listener.getsockname()[1]
    serve = subprocess.Popen([*TOOL, "serve", "drive", "--target", url, "--strict", "--report",
                              str(report)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    try:
        listener.settimeout(60)
        conn, _ = listener.accept()  # the board's end connects; this end is the client
        g = serial_grammar()
        request, size = g.encode_request("CG", [], "drive"), len(g.encode_reply(g.lookup("CG", "drive")))
        # pyserial's open of socket:// discards what arrived before it finished (its input
        # buffer reset): the first request is sent again until the board, now open, answers
        conn.settimeout(1)
        got, deadline = b"", time.monotonic() + 60
        while len(got) < size and time.monotonic() < deadline:
            if not got:
                conn.sendall(request)
            try:
                got += conn.recv(16)
            except TimeoutError:
                continue
        assert len(got) >= size, "the board never answered CG"
        conn.settimeout(10)
        conn.sendall(request)
        got = b""
        while len(got) < size:
            got += conn.recv(16)
        conn.close()
    finally:
        listener.close()
        serve.send_signal(signal.SIGTERM)
        serve.communicate(timeout=30)
    data = json.loads(report.read_text())
    assert data["violations"] == []
    assert any(n.startswith("reply-left-unread: not checked on this link") for n in data["not_checked"])
