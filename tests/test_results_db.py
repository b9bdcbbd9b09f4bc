"""The results database: runs recorded as they go, read back as their --json, refused when the
file is hostile, corrupt or newer, two writers at once, and the report site built from it."""
from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import threading

import pytest

from tetra_conformance.conformance.cli import main
from tetra_conformance.conformance.resultsdb import DBError, ResultsDB, RunWriter, schema
from tetra_conformance.conformance.resultsdb.check_runs import export as check_export
from tetra_conformance.conformance.resultsdb.fuzz_runs import export as fuzz_export
from tetra_conformance.conformance.resultsdb.read import get_run, list_runs

# a few cases of each kind: late answers cost 150 ms an exchange
CASES = ["--case", "DRV-AA", "--case", "DRV-FRM-001"]


def _rows(path, sql, args=()):
    c = sqlite3.connect(path)
    try:
        return c.execute(sql, args).fetchall()
    finally:
        c.close()


def test_two_check_runs_land_as_their_json_and_report_shows_the_regression(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    ref, late = tmp_path / "ref.json", tmp_path / "late.json"
    assert main(["check", "drive", *CASES, "--db", str(db), "--json", str(ref)]) == 0
    assert main(["check", "drive", *CASES, "--fault", "late-answer", "--db", str(db),
                 "--json", str(late)]) == 1
    capsys.readouterr()
    d = ResultsDB(db, create=False)
    try:
        runs = list_runs(d)
        assert [(r["kind"], r["status"], r["exit_code"]) for r in runs] == [("check", "done", 0),
                                                                           ("check", "done", 1)]
        for run, path in zip(runs, (ref, late)):
            report = json.loads(path.read_text())
            assert check_export(d, run["id"]) == report   # every field, every frame
            frames = sum(len(c["frames"]) for c in report["cases"])
            assert _rows(db, "SELECT COUNT(*) FROM cases WHERE run = ?", (run["id"],))[0][0] == len(report["cases"])
            assert _rows(db, "SELECT COUNT(*) FROM exchanges WHERE run = ? AND case_seq IS NOT NULL",
                         (run["id"],))[0][0] == 2 * frames
    finally:
        d.close()
    # the same site and regressions from the database as from the JSON files
    assert main(["report", "--db", str(db), "--html", str(tmp_path / "from-db")]) == 1
    out_db = capsys.readouterr().out
    assert main(["report", str(ref), str(late), "--html", str(tmp_path / "from-json")]) == 1
    out_json = capsys.readouterr().out
    assert "REGRESSED" in out_db and out_db.count("REGRESSED") == out_json.count("REGRESSED")
    assert (tmp_path / "from-db" / "index.html").read_text() == \
        (tmp_path / "from-json" / "index.html").read_text()


def test_runs_lists_and_shows_and_a_dead_run_reads_as_interrupted(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    d = ResultsDB(db)
    w = RunWriter.begin(d, "fuzz", {"board": "drive", "target": "model", "seed": 3}, total=100)
    w.case_row(0, ("0", "valid", None, "pass", None, None, None, None, "AA", 0.0, 0.001, 0.2, None))
    w.flush()
    # a process that is gone: what SIGKILL leaves
    d.write(lambda c: c.execute("UPDATE runs SET pid = 999999999, pid_start = 'x' WHERE id = ?", (w.id,)))
    d.close()
    assert main(["runs", "--db", str(db)]) == 0
    out = capsys.readouterr().out
    assert "interrupted" in out and "1/100" in out and f"fuzz --resume {w.id}" in out
    assert main(["runs", "show", str(w.id), "--db", str(db)]) == 0
    assert f"resume: tetra-conform fuzz --resume {w.id}" in capsys.readouterr().out
    assert main(["runs", "--db", str(db), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["status"] == "interrupted"
    assert main(["runs", "show", "7", "--db", str(db)]) == 2
    assert capsys.readouterr().err.strip() == f"error: {db}: no run 7"


def test_no_db_records_nothing_and_the_default_is_the_working_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("TETRA_DB", raising=False)
    assert main(["check", "drive", "--case", "DRV-AA-001", "--no-db"]) == 0
    assert not (tmp_path / "tetra-results.sqlite").exists()
    assert main(["check", "drive", "--case", "DRV-AA-001"]) == 0
    assert _rows(tmp_path / "tetra-results.sqlite", "SELECT kind, done FROM runs") == [("check", 1)]
    monkeypatch.setenv("TETRA_DB", str(tmp_path / "env.sqlite"))
    assert main(["check", "drive", "--case", "DRV-AA-001"]) == 0
    assert _rows(tmp_path / "env.sqlite", "SELECT kind FROM runs") == [("check",)]
    assert main(["check", "drive", "--no-db", "--web"]) == 2
    assert "does not go with --no-db" in capsys.readouterr().err


def test_a_replayed_finding_records_nothing_and_makes_no_database(tmp_path, monkeypatch, capsys):
    # fuzz --replay reproduces one finding: no campaign, no run to list
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("TETRA_DB", raising=False)
    assert main(["fuzz", "drive", "--target", "model", "--cases", "40", "--seed", "3", "--fault",
                 "no-range-checks", "--findings", "found", "--no-db"]) == 1
    finding = next((tmp_path / "found").glob("*.json"))
    assert main(["fuzz", "drive", "--target", "model", "--replay", str(finding)]) == 1
    assert "reproduced" in capsys.readouterr().out
    assert not (tmp_path / "tetra-results.sqlite").exists()
    for option in (["--web"], ["--db", str(tmp_path / "x.sqlite")]):
        assert main(["fuzz", "drive", "--target", "model", "--replay", str(finding), *option]) == 2
        assert f"--replay records nothing in the results database: {option[0]}" in capsys.readouterr().err
    assert not (tmp_path / "x.sqlite").exists()


def _newer(path):
    ResultsDB(path).close()
    c = sqlite3.connect(path)
    c.execute(f"PRAGMA user_version = {schema.SCHEMA_VERSION + 1}")
    c.commit()
    c.close()


def _trigger(path):
    ResultsDB(path).close()
    c = sqlite3.connect(path)
    c.execute("CREATE TRIGGER t AFTER INSERT ON cases BEGIN DELETE FROM runs; END")
    c.commit()
    c.close()


def _foreign(path):
    c = sqlite3.connect(path)
    c.execute("CREATE TABLE people (name TEXT)")
    c.commit()
    c.close()


def _corrupt(path):
    d = ResultsDB(path)
    w = RunWriter.begin(d, "check", {"board": "drive"}, total=1)
    for i in range(300):
        w.case(i, {"id": f"X-{i}", "verdict": "pass", "detail": "x" * 500})
    w.flush()
    d.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    d.close()
    data = bytearray(path.read_bytes())
    size = int.from_bytes(data[16:18], "big")
    for at in range(size, len(data), size):   # every page but the first: its b-tree header
        data[at:at + 12] = b"\x0b" * 12
    path.write_bytes(bytes(data))


def _bad_json(path):
    d = ResultsDB(path)
    RunWriter.begin(d, "check", {"board": "drive"}, total=1)
    d.write(lambda c: c.execute("UPDATE runs SET summary = '{\"pass\": 1' "))
    d.close()


def _wrong_type(path):
    d = ResultsDB(path)
    RunWriter.begin(d, "check", {"board": "drive"}, total=1)
    d.write(lambda c: c.execute("UPDATE runs SET board = x'3c7363726970743e'"))   # a blob
    d.close()


def _set_run(sql):
    def make(path):
        d = ResultsDB(path)
        RunWriter.begin(d, "check", {"board": "drive", "target": "reference"}, total=1)
        d.write(lambda c: c.execute(sql))
        d.close()
    return make


_fractional_count = _set_run("UPDATE runs SET done = 1.5")        # counts are whole numbers
_infinite_time = _set_run("UPDATE runs SET elapsed_s = 9e999")    # SQLite keeps inf; we never write it


def _missing_column(path):
    c = sqlite3.connect(path)
    c.execute(f"PRAGMA application_id = {schema.APPLICATION_ID}")
    c.execute("PRAGMA user_version = 1")
    for name, ddl in schema.TABLES.items():
        c.execute(ddl if name != "cases" else "CREATE TABLE cases (run INTEGER, seq INTEGER)")
    c.commit()
    c.close()


@pytest.mark.parametrize("make, says", [
    (lambda p: p.write_bytes(b"# not a database\n" * 10), "not an SQLite database (it starts with '# not a data')"),
    (_newer, "written by a newer tetra-conformance (schema version 2; this one knows up to 1)"),
    (_trigger, "holds a trigger 't' this tool did not make"),
    (_foreign, "not a tetra-conform results database (tables people)"),
    (_corrupt, "malformed"),
    (_bad_json, "run 1 summary is not JSON"),
    (_wrong_type, "run 1: board holds a bytes"),
    (_fractional_count, "run 1: done holds a float"),
    (_infinite_time, "run 1: elapsed_s holds a non-finite float (inf)"),
    (_missing_column, "the table 'cases' lacks the column(s) id, title"),
])
def test_a_hostile_corrupt_or_newer_database_is_one_line_and_exit_2(tmp_path, capsys, make, says):
    path = tmp_path / "bad.sqlite"
    make(path)
    before = path.read_bytes()
    readers = [["runs", "--db", str(path)], ["runs", "show", "1", "--db", str(path)]]
    if make not in (_fractional_count, _infinite_time):   # (report reads a run's cases, not these)
        readers.append(["report", "--db", str(path), "1"])
    # a bad value in one run's row is that run's problem: a new run is still written
    writers = [] if make in (_bad_json, _wrong_type, _fractional_count, _infinite_time) else \
        [["check", "drive", "--case", "DRV-AA-001", "--db", str(path)]]
    for argv in readers + writers:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, (argv, err)
        assert says in err, (argv, err)
    if make in (_newer, _trigger, _foreign):
        assert path.read_bytes() == before     # refused before anything was written


def test_an_older_database_is_migrated_forward_and_kept(tmp_path, monkeypatch):
    path = tmp_path / "old.sqlite"
    d = ResultsDB(path)
    RunWriter.begin(d, "check", {"board": "drive", "target": "reference"}, total=3)
    d.close()
    monkeypatch.setattr(schema, "SCHEMA_VERSION", 2)
    monkeypatch.setitem(schema.MIGRATIONS, 1, ["ALTER TABLE runs ADD COLUMN note TEXT"])
    d = ResultsDB(path)
    assert d.query("PRAGMA user_version")[0][0] == 2
    assert d.query("SELECT board, target, note FROM runs") == [("drive", "reference", None)]
    d.close()
    assert _rows(f"{path}.schema1.bak", "PRAGMA user_version")[0][0] == 1   # the file as it was
    monkeypatch.setattr(schema, "SCHEMA_VERSION", 1)
    with pytest.raises(DBError, match="newer"):
        ResultsDB(path)


def test_two_writers_at_once_both_land(tmp_path):
    """Two runs writing one file at the same moment, each committing case by case: SQLite's
    lock is taken in turn (BEGIN IMMEDIATE, retried), and every case of both is there."""
    path = tmp_path / "both.sqlite"
    ResultsDB(path).close()
    code = ("import sys; from tetra_conformance.conformance.resultsdb import ResultsDB, RunWriter\n"
            "d = ResultsDB(sys.argv[1]); w = RunWriter.begin(d, 'check', {'board': 'drive'}, total=400)\n"
            "for i in range(400):\n"
            "    w.case(i, {'id': f'C-{i}', 'verdict': 'pass'}); w.flush()\n"
            "w.finish('done', 0); print(w.id)\n")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-500:] for o in outs]
    ids = sorted(int(o[0]) for o in outs)
    assert len(set(ids)) == 2
    assert _rows(path, "SELECT run, COUNT(*) FROM cases GROUP BY run ORDER BY run") == [(i, 400) for i in ids]
    assert _rows(path, "SELECT status FROM runs") == [("done",), ("done",)]


def test_two_runs_starting_on_one_new_file_both_open_it(tmp_path):
    """Two runs started at once on a file that does not exist yet: the second sees it empty,
    then the first makes the tables while the second waits for the lock. It reads them as the
    first's instead of making them again ("table runs already exists" was its exit 2)."""
    path = tmp_path / "new.sqlite"
    first = sqlite3.connect(path, isolation_level=None, check_same_thread=False)
    first.execute("PRAGMA journal_mode = WAL")
    first.execute("BEGIN IMMEDIATE")
    schema.create(first)                  # made, not yet committed: the second still sees none
    made = threading.Timer(0.3, lambda: first.execute("COMMIT"))
    made.start()
    try:
        second = ResultsDB(path)
        RunWriter.begin(second, "check", {"board": "drive"}, total=1)
        second.close()
    finally:
        made.join()
        first.close()
    assert _rows(path, "SELECT kind FROM runs") == [("check",)]


def test_a_busy_lock_is_waited_for_then_given_up_with_one_line(tmp_path):
    path = tmp_path / "busy.sqlite"
    a, b = ResultsDB(path), ResultsDB(path)
    a.conn.execute("BEGIN IMMEDIATE")     # another run holds the write lock
    released = threading.Timer(0.5, lambda: a.conn.execute("COMMIT"))
    released.start()
    w = RunWriter.begin(b, "check", {"board": "drive"})   # waits, then lands
    assert w.id == 1
    a.conn.execute("BEGIN IMMEDIATE")
    b.conn.execute("PRAGMA busy_timeout = 100")
    with pytest.raises(DBError, match="locked"):
        b.write(lambda c: None, wait_s=0.3)
    a.conn.execute("COMMIT")
    a.close()
    b.close()


def test_a_database_failing_mid_run_is_said_once_and_the_run_goes_on(tmp_path):
    path = tmp_path / "gone.sqlite"
    d = ResultsDB(path)
    said = []
    w = RunWriter.begin(d, "check", {"board": "drive"}, warn=said.append)
    d.conn.close()                                  # the file went away under the run
    for i in range(3):
        w.case(i, {"id": f"C-{i}", "verdict": "pass"})
        w.flush()
    w.finish("done", 0)
    assert len(said) == 1 and "goes on without it" in said[0]


@pytest.mark.skipif(os.environ.get("TETRA_DB_LONG") is None, reason="set TETRA_DB_LONG=1")
def test_export_of_a_long_campaign_matches_its_json(tmp_path):
    db, js = tmp_path / "f.sqlite", tmp_path / "f.json"
    assert main(["fuzz", "drive", "--target", "model", "--fault", "no-range-checks", "--cases", "100000",
                 "--seed", "5", "--db", str(db), "--json", str(js), "--findings", str(tmp_path / "ff")]) == 1
    d = ResultsDB(db)
    assert fuzz_export(d, 1) == json.loads(js.read_text())
    assert get_run(d, 1)["done"] == 100000


def test_the_pages_escape_what_a_hostile_device_left_in_the_database(tmp_path):
    from tetra_conformance.conformance.web import pages
    evil = "<script>alert(1)</script><img src=x onerror=alert(2)>"
    d = ResultsDB(tmp_path / "evil.sqlite")
    w = RunWriter.begin(d, "fuzz", {"board": "drive", "target": evil, "label": evil, "seed": 1}, total=2)
    w.case_row(0, ("0", evil, None, "fail", "wrong-answer", evil, evil, None, evil, 0.0, 0.1, 1.0, None))
    w.finding(0, {"status": "confirmed", "rule": evil, "cause": evil, "detail": evil, "case_index": 0,
                  "input": evil.encode(), "replay": evil, "file": evil, "data": {"x": evil}})
    w.update(progress={"causes": [[evil, 1]], "findings": 1}, current=evil, error=evil)
    w.flush()
    d.write(lambda c: c.execute("UPDATE runs SET command = ?", (evil,)))
    run = get_run(d, w.id)
    for page in (pages.index_page(d), pages.run_page(d, w.id), pages.run_live(d, run)):
        assert "<script>alert" not in page and "<img src=x" not in page
        assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    d.close()


def test_an_address_in_use_for_the_live_page_is_one_line_before_the_run(tmp_path, capsys):
    import socket
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        assert main(["check", "drive", "--case", "DRV-AA-001", "--db", str(tmp_path / "p.sqlite"),
                     "--web", f"127.0.0.1:{port}"]) == 2
        err = capsys.readouterr().err.strip()
        assert err == f"error: --web: the page server did not start: 127.0.0.1:{port}: Address already in use"
        assert _rows(tmp_path / "p.sqlite", "SELECT COUNT(*) FROM runs") == [(0,)]
        assert main(["check", "drive", "--web", "nowhere"]) == 2
        assert "--web nowhere: expected HOST:PORT" in capsys.readouterr().err
    finally:
        s.close()
