"""A `check` run in the database and back: its cases as rows as they end, its exchanges as one
row per direction, and the run read back as the very report `check --json` writes (the test
holds the two equal). Fields this module does not know (a later `deaths` list, say) go to the
`extra` JSON columns, so nothing a run reports is lost."""
from __future__ import annotations

import json

from ..causes import cause_key
from .read import BLOB, INT, NUM, OR_NULL, STR, json_value, typed
from .store import DBError

CASE_KEYS = ("id", "title", "section", "level", "board", "command", "motion", "revisions",
             "verdict", "detail", "failure", "setting", "seconds", "frames")
CASE_COLUMNS = ("id", "title", "level", "verdict", "detail", "seconds", "command")
FRAME_COLUMNS = ("sent", "received", "step", "command", "t", "first_byte_ms", "last_byte_ms",
                 "max_gap_ms")
RUN_KEYS = ("tool", "created", "board", "target", "revision", "profile", "faults", "label",
            "tool_version", "started")
RUN_COLUMNS = ("board", "target", "revision", "profile", "label", "tool_version", "started")
NOT_EXTRA = set(RUN_COLUMNS) | {"faults", "summary", "cases", "restore_frames"}


# --- into rows -----------------------------------------------------------------------------------

def exchange_rows(frames, run_t0: float = 0.0):
    """(n, direction, step, command, t, data, first_byte_ms, last_byte_ms, max_gap_ms, extra)."""
    rows = []
    for n, f in enumerate(frames):
        extra = {k: v for k, v in f.items() if k not in FRAME_COLUMNS} or None
        t = f.get("t")
        first = f.get("first_byte_ms")
        rows.append((n, "sent", f.get("step"), f.get("command"), t, bytes.fromhex(f.get("sent") or ""),
                     None, None, None, json.dumps(extra) if extra else None))
        rows.append((n, "received", f.get("step"), f.get("command"),
                     None if t is None else round(t + (first or 0.0) / 1e3, 6),
                     bytes.fromhex(f.get("received") or ""), first, f.get("last_byte_ms"),
                     f.get("max_gap_ms"), None))
    return rows


def case_row(case: dict, started_s=None) -> tuple[dict, list]:
    failure = case.get("failure") or {}
    frames = case.get("frames") or []
    tested = [f for f in frames if f.get("first_byte_ms") is not None]
    first_test = next((f for f in tested if f.get("step") == "test"), tested[0] if tested else None)
    row = {k: case.get(k) for k in CASE_COLUMNS}
    row.update(rule=failure.get("rule"), step=failure.get("step"), started_s=started_s,
               cause="|".join(cause_key(case)) if case.get("verdict") in ("fail", "non-strict") else None,
               response_ms=first_test["first_byte_ms"] if first_test else None,
               extra={k: v for k, v in case.items() if k not in CASE_COLUMNS and k != "frames"})
    return row, exchange_rows(frames)


def run_fields(report: dict) -> dict:
    """The run columns a finished report sets (the rest of it goes to `extra`)."""
    return {**{k: report.get(k) for k in RUN_COLUMNS if k in report},
            "faults": list(report.get("faults") or []), "summary": report.get("summary"),
            "extra": {k: v for k, v in report.items() if k not in NOT_EXTRA}}


# --- back ---------------------------------------------------------------------------------------

def frames_of(db, run_id, case_seq):
    rows = db.query("SELECT n, direction, step, command, t, data, first_byte_ms, last_byte_ms, "
                    "max_gap_ms, extra FROM exchanges WHERE run = ? AND case_seq IS ? "
                    "ORDER BY n, direction DESC", (run_id, case_seq))
    return _frames(db, rows, f"run {run_id} case {case_seq}")


def _frames(db, rows, where):
    out = {}
    for row in rows:
        n, direction, step, command, t, blob, first, last, gap, extra = typed(
            db, f"{where} exchange", row, FRAME_KINDS)
        f = out.setdefault(n, {"sent": "", "received": "", "step": step, "command": command})
        if direction == "sent":
            f["sent"] = blob.hex(" ")
            f["t"] = t
            if extra:
                more = json_value(db, extra, f"{where} exchange {n}")
                if isinstance(more, dict):
                    f.update(more)
        else:
            f["received"] = blob.hex(" ")
            f.update(first_byte_ms=first, last_byte_ms=last, max_gap_ms=gap)
    return [_frame_order(out[n]) for n in sorted(out)]


FRAME_KINDS = (("n", INT), ("direction", STR), ("step", STR + OR_NULL), ("command", STR + OR_NULL),
               ("t", NUM + OR_NULL), ("data", BLOB), ("first_byte_ms", NUM + OR_NULL),
               ("last_byte_ms", NUM + OR_NULL), ("max_gap_ms", NUM + OR_NULL), ("extra", STR + OR_NULL))


def _frame_order(f):
    keys = ("sent", "received", "step", "command", "pieces", "t", "first_byte_ms", "last_byte_ms",
            "max_gap_ms")
    return {**{k: f[k] for k in keys if k in f}, **{k: v for k, v in f.items() if k not in keys}}


def export(db, run_id) -> dict:
    """The run as `check --json` reports it."""
    from .read import get_run
    run = get_run(db, run_id, ("id", "kind", "board", "target", "revision", "profile", "faults", "label",
                               "tool_version", "started", "summary", "extra"))
    if run["kind"] != "check":
        raise DBError(f"{db.path}: run {run_id} is a {run['kind']} run, not a check run")
    meta = {k: run[k] for k in ("board", "target", "revision", "profile", "faults", "label",
                                "tool_version", "started")}
    meta["faults"] = meta["faults"] or []
    extra = run["extra"] or {}
    out = {k: (meta[k] if k in meta else extra[k]) for k in RUN_KEYS if k in meta or k in extra}
    out.update({k: v for k, v in extra.items() if k not in out})
    restore = frames_of(db, run_id, None)
    if restore or "duration_s" in extra:
        out["restore_frames"] = restore
    out = _place_restore(out)
    out["summary"] = run["summary"]
    out["cases"] = cases_of(db, run_id)
    if out["summary"] is None:   # a run that never ended: its summary from what it recorded
        out["summary"] = summarise(out["cases"])
    # held to the shape a --json file is held to before anything reads it (a damaged or
    # hostile file may hold any value anywhere)
    from tetra_conformance.spec.schema import SchemaError
    from ..run_file import check_run
    try:
        return check_run(out)
    except SchemaError as exc:
        raise DBError(f"{db.path}: run {run_id} is not a check run as this tool writes one: {exc}") from None


def _place_restore(out):
    """restore_frames where check puts it: after restore_warnings."""
    if "restore_frames" not in out:
        return out
    frames = out.pop("restore_frames")
    keys = list(out)
    at = keys.index("restore_warnings") + 1 if "restore_warnings" in keys else len(keys)
    return {**{k: out[k] for k in keys[:at]}, "restore_frames": frames,
            **{k: out[k] for k in keys[at:]}}


def cases_of(db, run_id):
    rows = db.query("SELECT seq, id, title, level, verdict, detail, seconds, command, extra "
                    "FROM cases WHERE run = ? ORDER BY seq", (run_id,))
    frames = {}
    for r in db.query("SELECT case_seq, n, direction, step, command, t, data, first_byte_ms, "
                      "last_byte_ms, max_gap_ms, extra FROM exchanges WHERE run = ? AND case_seq "
                      "IS NOT NULL ORDER BY case_seq, n, direction DESC", (run_id,)):
        frames.setdefault(typed(db, f"run {run_id} exchange", r[:1], (("case_seq", INT),))[0], []).append(r[1:])
    out = []
    for row in rows:
        seq, cid, title, level, verdict, detail, seconds, command, extra = typed(
            db, f"run {run_id} case", row, CASE_KINDS)
        extra = json_value(db, extra, f"run {run_id} case {seq}") or {}
        if not isinstance(extra, dict):
            raise DBError(f"{db.path}: run {run_id} case {seq}: extra is not an object")
        c = {"id": cid, "title": title, "level": level, "verdict": verdict, "detail": detail,
             "seconds": seconds, "command": command, **extra,
             "frames": _frames(db, frames.get(seq, []), f"run {run_id} case {seq}")}
        out.append({**{k: c[k] for k in CASE_KEYS if k in c},
                    **{k: v for k, v in c.items() if k not in CASE_KEYS}})
    return out


CASE_KINDS = (("seq", INT), ("id", STR), ("title", STR + OR_NULL), ("level", STR + OR_NULL),
              ("verdict", STR), ("detail", STR + OR_NULL), ("seconds", NUM + OR_NULL),
              ("command", STR + OR_NULL), ("extra", STR + OR_NULL))


def summarise(cases):
    out = {"pass": 0, "fail": 0, "non-strict": 0, "skipped": 0}
    for c in cases:
        if c.get("verdict") in out:
            out[c["verdict"]] += 1
    return out


def recorded_ids(db, run_id) -> set:
    return {r[0] for r in db.query("SELECT id FROM cases WHERE run = ?", (run_id,))}


class RecordedDeath:
    """A target's death as a recorded run reported it (`deaths` of its report): what a Result,
    its report and its JUnit entry read of a live supervisor's Death."""

    def __init__(self, data: dict):
        self.data = data
        for k in ("how", "text", "site", "recovered", "restarted", "stderr_tail", "stdout_tail",
                  "exit_status", "signal", "case", "silent_s"):
            setattr(self, k, data.get(k))
        self.stderr_tail = self.stderr_tail or ""
        self.how = self.how or "died"   # a killed session's case keeps only the site

    def to_json(self) -> dict:
        return dict(self.data)


def results_from(cases: list[dict], deaths=()):
    """Result objects of recorded cases (a resumed run's report covers its earlier cases too);
    their to_json() is what was recorded: the host's stalls on each exchange, the tries judged
    again, and a death (its entry in the run's `deaths`)."""
    from ..case import Case, Result
    from ..links import Exchange

    def ms(v):
        return None if v is None else v / 1e3

    by_case = {d.get("case"): d for d in deaths if isinstance(d, dict)}
    out = []
    for c in cases:
        case = Case(c["id"], c.get("title") or "", c.get("section") or "", c.get("level") or "",
                    c.get("board") or "", run=None, motion=bool(c.get("motion")),
                    revisions=tuple(c.get("revisions") or ()), command=c.get("command"),
                    setting=c.get("setting"))
        ex = [Exchange(bytes.fromhex(f.get("sent") or ""), bytes.fromhex(f.get("received") or ""),
                       f.get("t") or 0.0, ms(f.get("first_byte_ms")), ms(f.get("last_byte_ms")),
                       ms(f.get("max_gap_ms")) or 0.0, f.get("step") or "test", f.get("command"),
                       tuple(f.get("pieces") or ()), host_stall=ms(f.get("host_stall_ms")) or 0.0)
              for f in c.get("frames") or []]
        judged_again = list(c.get("judged_again_host_stall_ms") or [])
        died = by_case.get(c["id"]) if "death" in c else None
        out.append(Result(case, c["verdict"], c.get("detail") or "", ex, c.get("seconds") or 0.0,
                          c.get("failure"), death=RecordedDeath(died or {"site": c["death"]})
                          if "death" in c else None, judged_again=judged_again,
                          not_judged=bool(judged_again) and c["verdict"] == "skipped"))
    return out
