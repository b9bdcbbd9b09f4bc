"""One run's rows, written as the run goes: a case and its exchanges are committed together
as the case ends (cases of the in-process model, thousands a second, are committed together
at most every `commit_every_s`), with the run's progress, so a killed run keeps every case
up to the one in flight. A database that fails mid-run is said once on stderr and the run goes
on without it: the run itself, and its --json, matter more."""
from __future__ import annotations

import json
import queue
import shlex
import sys
import threading
import time

from .liveness import effective_status, this_process
from .store import DBError

CASE_COLUMNS = ("run, seq, id, title, level, verdict, rule, cause, detail, step, command, started_s, "
                "seconds, response_ms, extra")
FINDING_COLUMNS = ("run, n, status, rule, cause, detail, case_index, count, input, expected, got, "
                   "replay, file, data")
RUN_COLUMNS = ("board", "target", "label", "profile", "revision", "tool_version", "seed", "started")


def _marks(columns: str) -> str:
    return ", ".join("?" for _ in columns.split(","))


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def dumps(value) -> str | None:
    return None if value is None else json.dumps(value, separators=(",", ":"), default=str)


def text_safe(value):
    """A value SQLite can store: a str holding what UTF-8 cannot encode (a command line's
    undecodable byte arrives as a lone surrogate, '\\udcff') keeps it as a backslash escape."""
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    return value


class RunWriter:
    def __init__(self, db, run_id: int, elapsed0: float = 0.0, commit_every_s: float = 0.0,
                 warn=None):
        self.db = db
        self.id = run_id
        self.elapsed0 = elapsed0
        self.t_start = time.monotonic()
        self.commit_every_s = commit_every_s
        self.warn = warn or (lambda text: print(f"warning: {text}", file=sys.stderr))
        self.failed = None
        self._cases: list[tuple] = []
        self._exchanges: list[tuple] = []
        self._findings: dict[int, tuple] = {}
        self._run: dict = {}
        self._done = None
        self._last_commit = 0.0
        self._thread = None

    # --- starting -----------------------------------------------------------------------------

    @classmethod
    def begin(cls, db, kind, meta, *, total=None, options=None, argv=None, **kw) -> "RunWriter":
        pid, host, start = this_process()
        cols = {k: meta.get(k) for k in RUN_COLUMNS}
        cols.update(kind=kind, faults=dumps(list(meta.get("faults") or [])), status="running",
                    total=total, options=dumps(options or {}), pid=pid, host=host, pid_start=start,
                    heartbeat=time.time(), started=meta.get("started") or now_iso(),
                    extra=dumps({"limits": meta["limits"]}) if meta.get("limits") else None,
                    command=shlex.join(argv if argv is not None else ["tetra-conform", *sys.argv[1:]]))
        cols = {k: text_safe(v) for k, v in cols.items()}
        names = ", ".join(cols)
        marks = ", ".join("?" for _ in cols)
        run_id = db.write(lambda c: c.execute(f"INSERT INTO runs ({names}) VALUES ({marks})",
                                              tuple(cols.values())).lastrowid)
        return cls(db, run_id, **kw)

    @classmethod
    def claim(cls, db, run_id, **kw) -> "RunWriter":
        """An interrupted run taken up again by --resume: this process now writes it."""
        pid, host, start = this_process()

        def take(c):
            row = c.execute("SELECT status, pid, host, pid_start, heartbeat, elapsed_s FROM runs "
                            "WHERE id = ?", (run_id,)).fetchone()
            if row is None:
                raise DBError(f"{db.path}: no run {run_id}")
            status = effective_status(*row[:5])
            if status != "interrupted":
                raise DBError(f"{db.path}: run {run_id} is {status}" + (
                    f" (pid {row[1]} on {row[2]})" if status == "running" else "") +
                    ": only an interrupted run can be resumed")
            c.execute("UPDATE runs SET status = 'running', pid = ?, host = ?, pid_start = ?, "
                      "heartbeat = ?, resumed = resumed + 1, ended = NULL, exit_code = NULL, "
                      "error = NULL WHERE id = ?", (pid, host, start, time.time(), run_id))
            return float(row[5] or 0.0)
        elapsed = db.write(take)
        return cls(db, run_id, elapsed0=elapsed, **kw)

    # --- as the run goes ----------------------------------------------------------------------

    def elapsed(self) -> float:
        return self.elapsed0 + time.monotonic() - self.t_start

    def case(self, seq, row: dict, exchanges=()):
        """row: the case's columns (id, verdict, ...); exchanges: (n, direction, step, command,
        t, data, first_byte_ms, last_byte_ms, max_gap_ms, extra JSON) tuples."""
        if self.failed:
            return
        self._cases.append((self.id, seq, row.get("id"), row.get("title"), row.get("level"),
                            row.get("verdict"), row.get("rule"), row.get("cause"), row.get("detail"),
                            row.get("step"), row.get("command"), row.get("started_s"),
                            row.get("seconds"), row.get("response_ms"), dumps(row.get("extra"))))
        self._exchanges.extend((self.id, seq, *e) for e in exchanges)
        self._done = seq + 1 if self._done is None else max(self._done, seq + 1)

    def case_row(self, seq, row: tuple, exchanges=()):
        """case(), with the row already a tuple: (id, title, level, verdict, rule, cause,
        detail, step, command, started_s, seconds, response_ms, extra JSON). The fast path
        of a campaign's thousands of cases a second."""
        if self.failed:
            return
        self._cases.append((self.id, seq, *row))
        run = self.id
        self._exchanges.extend((run, seq, *e) for e in exchanges)
        self._done = seq + 1

    def run_exchanges(self, exchanges):
        """Exchanges of the run itself (its final restore), not of a case."""
        if not self.failed:
            self._exchanges.extend((self.id, None, *e) for e in exchanges)

    def finding(self, n, row: dict):
        if self.failed:
            return
        self._findings[n] = (self.id, n, row["status"], row["rule"], row.get("cause"), row.get("detail"),
                             row.get("case_index"), row.get("count", 1), row.get("input"),
                             dumps(row.get("expected")), dumps(row.get("got")), row.get("replay"),
                             row.get("file"), dumps(row.get("data")))

    def update(self, **cols):
        """Run columns to write with the next commit (JSON columns given as values)."""
        for k, v in cols.items():
            self._run[k] = dumps(v) if k in ("state", "progress", "summary", "extra", "faults",
                                             "options") else text_safe(v)

    def due(self) -> bool:
        return time.monotonic() - self._last_commit >= self.commit_every_s

    def flush(self, force: bool = True):
        """Commit what is buffered: always when forced, else when `commit_every_s` has passed."""
        if self.failed or not (force or self.due()):
            return
        cases, exchanges, findings = self._cases, self._exchanges, list(self._findings.values())
        run = dict(self._run, heartbeat=time.time(), elapsed_s=round(self.elapsed(), 3))
        if self._done is not None:
            run["done"] = self._done

        def write(c):
            if cases:
                c.executemany(f"INSERT OR REPLACE INTO cases ({CASE_COLUMNS}) VALUES ({_marks(CASE_COLUMNS)})",
                              cases)
            if exchanges:
                c.executemany("INSERT INTO exchanges (run, case_seq, n, direction, step, command, t, "
                              "data, first_byte_ms, last_byte_ms, max_gap_ms, extra) "
                              "VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", exchanges)
            if findings:
                c.executemany(f"INSERT OR REPLACE INTO findings ({FINDING_COLUMNS}) "
                              f"VALUES ({_marks(FINDING_COLUMNS)})", findings)
            c.execute(f"UPDATE runs SET {', '.join(f'{k} = ?' for k in run)} WHERE id = ?",
                      (*run.values(), self.id))
        self._cases, self._exchanges, self._findings, self._run = [], [], {}, {}
        self._last_commit = time.monotonic()
        if self.commit_every_s > 0:   # grouped cases: committed beside the run, in order
            self._in_background(write)
            return
        try:
            self.db.write(write)
        except DBError as exc:
            self._fail(exc)

    def _in_background(self, write):
        """A committer thread: SQLite works without the GIL, so on two cores the commits of a
        fast campaign cost it less time. The queue is short: a slow disk slows the run rather
        than letting rows pile up unwritten."""
        if self._thread is None:
            self._queue = queue.Queue(maxsize=4)
            self._thread = threading.Thread(target=self._committer, name="results-db", daemon=True)
            self._thread.start()
        self._queue.put(write)

    def _committer(self):
        while True:
            write = self._queue.get()
            if write is None:
                return
            if not self.failed:
                try:
                    self.db.write(write)
                except DBError as exc:
                    self._fail(exc)

    def finish(self, status, exit_code=None, error=None, **cols):
        self.update(status=status, exit_code=exit_code, error=error, ended=now_iso(), current=None,
                    **cols)
        self.flush(force=True)
        if self._thread is not None:   # every commit made before the command ends
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def _fail(self, exc):
        self.failed = exc
        self.warn(f"results database: {exc}; this run goes on without it")
