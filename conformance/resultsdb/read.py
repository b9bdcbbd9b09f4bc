"""Reading runs back: the list `runs` prints, one run as `runs show` and the web pages show it.
Every value comes from a file that may have been written by anything, so each is checked for
its type here and JSON columns go through the bounded reader."""
from __future__ import annotations

import math

from tetra_conformance.spec import untrusted_json

from .liveness import effective_status
from .store import DBError

LIST_COLUMNS = ("id", "kind", "board", "target", "label", "profile", "revision", "faults",
                "tool_version", "seed", "started", "ended", "status", "exit_code", "total", "done",
                "current", "elapsed_s", "summary", "error", "resumed", "command", "pid", "host",
                "pid_start", "heartbeat", "progress")
JSON_COLUMNS = {"faults", "summary", "progress", "options", "state", "extra"}
TEXT = (str, type(None))
WHOLE = (int, type(None))
NUMBER = (int, float, type(None))
TYPES = {"id": (int,), "done": WHOLE, "total": WHOLE, "seed": WHOLE, "exit_code": WHOLE,
         "elapsed_s": NUMBER, "resumed": WHOLE, "pid": WHOLE, "heartbeat": NUMBER}


INT, NUM, STR, BLOB = (int,), (int, float), (str,), (bytes,)
OR_NULL = (type(None),)


def _foreign(v, kind) -> bool:
    """True where `v` is not what this tool writes into a column of `kind`: another type, a
    bool, or a float that is not finite (SQLite keeps inf; nothing here writes it)."""
    return (not isinstance(v, kind) or isinstance(v, bool)
            or (isinstance(v, float) and not math.isfinite(v)))


def _refused(db, where, name, v) -> DBError:
    what = f"a non-finite float ({v})" if isinstance(v, float) and not math.isfinite(v) \
        else f"a {type(v).__name__}"
    return DBError(f"{db.path}: {where}: {name} holds {what}, not what this tool writes there")


def typed(db, where, row, kinds):
    """`row` held to `kinds` ((name, types) per value): a value of another type (a hostile or
    damaged file) is a DBError naming the run and the column."""
    for v, (name, kind) in zip(row, kinds):
        if _foreign(v, kind):
            raise _refused(db, where, name, v)
    return row


def json_value(db, text, where):
    """A JSON column's value, or DBError naming the file and the place."""
    if text is None:
        return None
    if not isinstance(text, str):
        raise DBError(f"{db.path}: {where} is not JSON text")
    try:
        return untrusted_json.loads(text)
    except untrusted_json.JsonInputError as exc:
        raise DBError(f"{db.path}: {where} is not JSON ({exc})") from None


def _row(db, names, values) -> dict:
    d = dict(zip(names, values))
    rid = d.get("id")
    for k, v in d.items():
        if k in JSON_COLUMNS:
            d[k] = json_value(db, v, f"run {rid} {k}")
        elif _foreign(v, TYPES.get(k, TEXT)):
            raise _refused(db, f"run {rid}", k, v)
    if not isinstance(d.get("faults"), (list, type(None))):
        raise DBError(f"{db.path}: run {rid}: faults is not a list")
    for k in ("summary", "progress", "options", "state", "extra"):
        if k in d and not isinstance(d[k], (dict, type(None))):
            raise DBError(f"{db.path}: run {rid}: {k} is not an object")
    d["status"] = effective_status(d.get("status"), d.get("pid"), d.get("host"), d.get("pid_start"),
                                   d.get("heartbeat"))
    return d


def list_runs(db, board=None, last=None, kind=None) -> list[dict]:
    where, args = [], []
    if board:
        where.append("board = ?")
        args.append(board)
    if kind:
        where.append("kind = ?")
        args.append(kind)
    sql = f"SELECT {', '.join(LIST_COLUMNS)} FROM runs"
    if where:
        sql += " WHERE " + " AND ".join(where)
    sql += " ORDER BY id DESC"
    if last:
        sql += f" LIMIT {int(last)}"
    rows = [_row(db, LIST_COLUMNS, r) for r in db.query(sql, args)]
    return rows[::-1]


def get_run(db, run_id, columns=LIST_COLUMNS + ("options", "state", "extra")) -> dict:
    rows = db.query(f"SELECT {', '.join(columns)} FROM runs WHERE id = ?", (run_id,))
    if not rows:
        raise DBError(f"{db.path}: no run {run_id}")
    return _row(db, columns, rows[0])


def latest_check_runs(db, per_target: int = 2) -> list[int]:
    """The last `per_target` finished check runs of each board and target, oldest first."""
    ids = []
    for board, target in db.query("SELECT DISTINCT board, target FROM runs WHERE kind = 'check' "
                                  "ORDER BY board, target"):
        rows = db.query("SELECT id FROM runs WHERE kind = 'check' AND board IS ? AND target IS ? "
                        "AND status = 'done' ORDER BY id DESC LIMIT ?", (board, target, per_target))
        ids += sorted(r[0] for r in rows)
    return ids


def summary_text(run: dict) -> str:
    s = run.get("summary") or {}
    p = run.get("progress") or {}
    kind = run.get("kind")
    if kind == "check":
        if not s:
            return f"{run.get('done') or 0} case(s) recorded"
        return (f"{s.get('pass', 0)} passed, {s.get('fail', 0)} failed"
                + (f", {s['non-strict']} non-strict" if s.get("non-strict") else "")
                + (f", {s['skipped']} skipped" if s.get("skipped") else ""))
    if kind == "fuzz":
        n = s.get("cases", run.get("done") or 0)
        found = p.get("findings", 0)
        return f"{_num(n)} cases, {_num(found)} finding(s)"
    if kind == "replay":
        return (f"{s.get('files', 0)} file(s), {s.get('violations', 0)} violation(s)"
                + (f", {s['unreadable']} unreadable" if s.get("unreadable") else ""))
    if kind == "clientcheck":
        return f"{s.get('frames', 0)} frame(s), {s.get('violations', 0)} violation(s)"
    return ""


def _num(v):
    return f"{v:,}" if isinstance(v, int) else str(v)


def findings(db, run_id, limit=200) -> list[dict]:
    out = []
    for row in db.query("SELECT n, status, rule, cause, detail, case_index, count, input, replay, file "
                        "FROM findings WHERE run = ? ORDER BY n LIMIT ?", (run_id, limit)):
        n, status, rule, cause, detail, case, count, data, replay, file = typed(
            db, f"run {run_id} finding", row, FINDING_KINDS)
        out.append({"n": n, "status": status, "rule": rule, "cause": cause, "detail": detail,
                    "case": case, "count": count, "input": data or b"", "replay": replay, "file": file})
    return out


FINDING_KINDS = (("n", INT), ("status", STR), ("rule", STR), ("cause", STR + OR_NULL),
                 ("detail", STR + OR_NULL), ("case_index", INT + OR_NULL), ("count", INT),
                 ("input", BLOB + OR_NULL), ("replay", STR + OR_NULL), ("file", STR + OR_NULL))


def causes_so_far(db, run_id, limit=20) -> list[tuple[str, int]]:
    """(cause, cases) of a run's failures so far, largest first, from its cases."""
    rows = db.query("SELECT COALESCE(cause, rule, 'case-check'), COUNT(*) FROM cases WHERE run = ? "
                    "AND verdict IN ('fail', 'non-strict') GROUP BY 1 ORDER BY 2 DESC, 1 LIMIT ?",
                    (run_id, limit))
    return [(str(c), int(n)) for c, n in rows]


def response_times(db, run_id, buckets=300) -> list[tuple[float, float, float]]:
    """(first case, median-ish, slowest) response time in ms per bucket of cases, at most
    `buckets` of them, so the plot stays small however long the run."""
    (n,), = db.query("SELECT COALESCE(MAX(seq), 0) + 1 FROM cases WHERE run = ?", (run_id,))
    width = max(1, -(-int(n) // buckets))
    rows = db.query("SELECT seq / ? AS b, MIN(seq), AVG(response_ms), MAX(response_ms) FROM cases "
                    "WHERE run = ? AND response_ms IS NOT NULL GROUP BY b ORDER BY b",
                    (width, run_id))
    out = []
    for _, first, avg, top in rows:
        if all(isinstance(v, (int, float)) for v in (first, avg, top)):
            out.append((float(first), float(avg), float(top)))
    return out
