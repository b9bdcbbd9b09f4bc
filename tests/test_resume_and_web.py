"""A campaign killed with SIGKILL and resumed ends as the same campaign run without a break; an
interrupted check runs the cases it did not reach; the live page of a running campaign, loaded
twice in headless Chromium, shows its progress grow (and reads with scripts off)."""
from __future__ import annotations

import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from tetra_conformance.conformance.cli import main
from tetra_conformance.conformance.resultsdb import ResultsDB
from tetra_conformance.conformance.resultsdb.check_runs import export as check_export
from tetra_conformance.conformance.resultsdb.fuzz_runs import export as fuzz_export

from browser import Dom, dump_url

CAMPAIGN = ["fuzz", "drive", "--target", "model", "--fault", "no-range-checks", "--seed", "5"]


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "tetra_conformance", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _done(db):
    try:
        c = sqlite3.connect(db, timeout=5)
        try:
            row = c.execute("SELECT id, done FROM runs ORDER BY id DESC LIMIT 1").fetchone()
        finally:
            c.close()
    except sqlite3.Error:
        return None, 0
    return row or (None, 0)


def _kill_when(proc, db, cases, limit_s=120):
    """SIGKILL the run once it has recorded `cases` cases: what a power cut leaves."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        run, done = _done(db)
        if done >= cases:
            proc.send_signal(signal.SIGKILL)
            proc.communicate()
            return run, done
        assert proc.poll() is None, f"the run ended before it was killed: {proc.communicate()[1][-800:]}"
        time.sleep(0.05)
    proc.kill()
    pytest.fail("the run recorded too few cases in time")


def _rows(db, sql):
    c = sqlite3.connect(db)
    try:
        return c.execute(sql).fetchall()
    finally:
        c.close()


def test_a_killed_campaign_resumed_equals_the_uninterrupted_one(tmp_path, capsys):
    findings = str(tmp_path / "findings")
    n = "3000"
    killed, whole = str(tmp_path / "killed.sqlite"), str(tmp_path / "whole.sqlite")
    proc = _cli(*CAMPAIGN, "--cases", n, "--db", killed, "--findings", findings)
    run, done = _kill_when(proc, killed, 400)
    assert 400 <= done < int(n)
    assert main(["runs", "--db", killed]) == 0
    assert "interrupted" in capsys.readouterr().out
    assert main(["fuzz", "--resume", str(run), "--db", killed, "--json", str(tmp_path / "resumed.json")]) == 1
    assert main([*CAMPAIGN, "--cases", n, "--db", whole, "--findings", findings,
                 "--json", str(tmp_path / "whole.json")]) == 1
    out = capsys.readouterr()
    assert "resuming run 1" in out.err
    cases = "SELECT seq, id, title, verdict, rule, cause, detail, command, response_ms FROM cases ORDER BY seq"
    a, b = _rows(killed, cases), _rows(whole, cases)
    assert len(a) == int(n) and a == b                      # every case, its verdict and cause
    frames = "SELECT case_seq, direction, data FROM exchanges ORDER BY case_seq, n, direction"
    assert _rows(killed, frames) == _rows(whole, frames)    # every byte sent and received
    found = "SELECT n, status, rule, cause, case_index, count, input, file FROM findings ORDER BY n"
    assert _rows(killed, found) == _rows(whole, found) and _rows(whole, found)
    assert _rows(killed, "SELECT status, exit_code, resumed, done FROM runs") == [("done", 1, 1, int(n))]
    resumed, uninterrupted = (json.loads((tmp_path / f).read_text()) for f in ("resumed.json", "whole.json"))
    for d in (resumed, uninterrupted):
        d.pop("seconds"), d.pop("exec_per_s")
    assert resumed == uninterrupted                          # findings, shrunk inputs, counts, kinds
    for db, js in ((killed, "resumed.json"), (whole, "whole.json")):
        d = ResultsDB(db)
        assert fuzz_export(d, 1) == json.loads((tmp_path / js).read_text())   # the JSON is an export
        d.close()


def test_an_interrupted_check_runs_the_cases_it_did_not_reach(tmp_path, capsys):
    db = str(tmp_path / "c.sqlite")
    only = ["--case", "DRV-BE", "--case", "DRV-AA"]
    proc = _cli("check", "drive", "--fault", "late-answer", *only, "--db", db)
    run, done = _kill_when(proc, db, 2)
    assert main(["check", "--resume", str(run), "--fault", "late-answer", "--db", db]) == 2
    assert "give only outputs" in capsys.readouterr().err
    assert main(["check", "--resume", str(run), "--db", db, "--json", str(tmp_path / "r.json")]) == 1
    report = json.loads((tmp_path / "r.json").read_text())
    ids = [c["id"] for c in report["cases"]]
    assert len(ids) == 8 and ids == sorted(ids, key=lambda i: (not i.startswith("DRV-AA"), i))
    # the recorded fault came back with the resume: its answers are late (on a loaded machine a
    # 150 ms delay may also outrun the 300 ms wait for the whole answer: no-answer, same cause)
    assert report["faults"] == ["late-answer"]
    rules = {c["failure"]["rule"] for c in report["cases"] if c["verdict"] == "fail"}
    assert rules and rules <= {"late-answer", "no-answer"}, rules
    d = ResultsDB(db)
    assert check_export(d, run) == report
    d.close()
    assert main(["check", "--resume", str(run), "--db", db]) == 2   # a finished run is not resumed
    assert "is done: only an interrupted run" in capsys.readouterr().err


def _children(pid):
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = open(f"/proc/{entry}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _progress(dom_text):
    el = Dom(dom_text).find("span", id="progress")
    assert el, dom_text[:2000]
    m = re.match(r"([\d,]+) / ([\d,]+) cases", el[0][2])
    return int(m.group(1).replace(",", "")), m.group(2), el[0][1]


def test_the_live_page_shows_progress_grow_in_chromium(tmp_path):
    db = str(tmp_path / "w.sqlite")
    proc = _cli(*CAMPAIGN, "--cases", "100000", "--db", db, "--findings", str(tmp_path / "f"),
                "--web", "127.0.0.1:0")
    try:
        url, deadline = None, time.monotonic() + 90
        while url is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            assert line or proc.poll() is None, "the campaign ended before its page was served"
            m = re.search(r"live page: (http://127\.0\.0\.1:\d+/runs/\d+)", line)
            url = m.group(1) if m else None
        assert url, "no live page"
        web = _children(proc.pid)
        first = dump_url(url)
        time.sleep(1.5)
        second = dump_url(url)
        (n1, total, _), (n2, _, _) = _progress(first), _progress(second)
        assert total == "100,000" and 0 <= n1 < n2 < 100000
        live = Dom(second).find("section", id="live")[0][1]
        assert int(live.get("data-updates", 0)) >= 1       # updated in place, without a reload
        off = dump_url(url, scripts=False, budget_ms=500)
        assert "this page reloads itself every 3 s" in off and _progress(off)[0] >= n2
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
    deadline = time.monotonic() + 15                          # the page server ends with the run
    while any(os.path.exists(f"/proc/{p}") and not open(f"/proc/{p}/stat").read().split()[2] == "Z"
              for p in web) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in web if os.path.exists(f"/proc/{p}")
                and open(f"/proc/{p}/stat").read().split()[2] != "Z"], "the page server outlived its run"
