"""A fuzz campaign in the database: each case as it ends (its input with the probe as sent, the
answer's pieces), the findings with their counts as they grow, and where the campaign is (what
`fuzz --resume` continues from), written with the case that got it there.

The recorder listens on `Campaign.on_case`; it reads the campaign's objects by their fields
only, and takes the two conversions that are the fuzz package's own (`finding_json`,
`checkpoint`, from fuzz/resume.py) as arguments, so this package does not import the fuzzer."""
from __future__ import annotations

import json
import time

from .read import INT, STR, json_value, typed
from .store import DBError

COMMIT_EVERY_MODEL_S = 0.05   # the in-process model runs thousands of cases a second


class FuzzRecorder:
    def __init__(self, writer, finding_json, checkpoint, replay_command, numbered=None):
        self.w = writer
        self.finding_json = finding_json
        self.checkpoint = checkpoint
        self.replay_command = replay_command    # finding file -> the command that replays it
        self._n = dict(numbered or {})          # id(Finding) -> its row
        self._written: dict[int, tuple] = {}
        self._told = None                       # the last case told
        self._s = None
        self._counts = {}                       # id(Finding) -> its count at the last commit
        self._last = time.monotonic()

    def on_case(self, done, s, recent, target):
        """Campaign.on_case: the case as rows; at a commit, where the campaign is with them."""
        now = time.monotonic()
        w = self.w
        self._told, self._s = done, s
        if w.failed:
            return
        problems = done.problems
        t0 = w.elapsed0 + self._last - w.t_start
        seconds = now - self._last
        self._last = now
        pieces = done.pieces
        inp = done.input
        if pieces:
            first = round(pieces[0][0] * 1e3, 3)
            got = pieces[0][1] if len(pieces) == 1 else b"".join(d for _, d in pieces)
            last = round(pieces[-1][0] * 1e3, 3)
            gap = round(max(b[0] - a[0] for a, b in zip(pieces, pieces[1:])) * 1e3, 3) \
                if len(pieces) > 1 else 0.0
            t_got = round(t0 + first / 1e3, 6)
        else:
            first = last = t_got = None
            got, gap = b"", 0.0
        if problems:
            p = problems[0]
            rule = str(p.rule)
            cause = s.causes.get((rule, p.key))
            extra = _dumps({"problems": [[str(q.rule), q.key, q.detail] for q in problems[1:]]}) \
                if len(problems) > 1 else None
            row = (str(done.index), inp.kind, None, "fail", rule, cause[1] if cause else rule,
                   p.detail, None, inp.base, round(t0, 6), round(seconds, 6), first, extra)
        else:
            row = (str(done.index), inp.kind, None, "pass", None, None, None, None, inp.base,
                   round(t0, 6), round(seconds, 6), first, None)
        chunks = done.written.chunks
        # the pieces it was written in, where a pause between them matters (inter-byte timing)
        sent_extra = _dumps({"pieces": [len(c) for c, _ in chunks], "pauses_s": [pz for _, pz in chunks]}) \
            if any(pz for _, pz in chunks[:-1]) else None
        w.case_row(done.index, row, (
            (0, "sent", "test", inp.base, round(t0, 6), done.written.data, None, None, None, sent_extra),
            (0, "received", "test", inp.base, t_got, got, first, last, gap, None)))
        if w.due():
            self._checkpoint(s, done.index + 1, recent, bool(problems), target)
            w.flush()

    def _checkpoint(self, s, next_case, recent, prev_failed, target):
        """Where the campaign is, written with the cases up to it (what --resume goes on from;
        rows after it, of a Ctrl-C between two commits, are forgotten by the resume)."""
        self.w.update(state=self.checkpoint(s, next_case, recent, prev_failed, target),
                      progress=progress_of(s), current=str(next_case))
        self._counts = {id(f): f.count for fs in (s.findings, s.unconfirmed) for f in fs}
        self._findings(s)

    def _findings(self, s):
        """The findings as they stood after the last case told (a finding of the case in
        flight, or its count, waits for that case)."""
        for status, fs in (("confirmed", s.findings), ("unconfirmed", s.unconfirmed)):
            for f in fs:
                count = self._counts.get(id(f))
                if count is None:
                    continue
                n = self._n.setdefault(id(f), len(self._n))
                mark = (status, count, f.path, f.detail, len(f.input))
                if self._written.get(n) == mark:
                    continue
                self._written[n] = mark
                d = dict(self.finding_json(f), count=count)
                self.w.finding(n, {
                    "status": status, "rule": str(f.rule), "cause": f.key, "detail": f.detail,
                    "case_index": f.case, "count": count, "input": f.input.data,
                    "expected": f.expected, "got": [list(g) for g in f.got],
                    "replay": self.replay_command(f.path) if f.path else None,
                    "file": f.path, "data": d})

    def finish(self, summary, exit_code, campaign=None, status="done", error=None, s=None):
        """The command ended. A campaign that ran to its end is written whole (the case a
        final `break` left untold, the end checks' findings, the summary as --json has it); one
        stopped by Ctrl-C or an error keeps its cases, and its place as of the last commit."""
        s = s if s is not None else self._s
        if status == "done" and campaign is not None and s is not None and not self.w.failed:
            last = campaign.last_done
            if last is not None and last is not self._told:
                self.on_case(last, s, [], _NoTarget)
            self._checkpoint(s, s.cases, [], False, _NoTarget)
        elif s is not None and not self.w.failed:
            self.w.update(progress=progress_of(s))
        if summary is not None:
            self.w.update(summary=summary)
        self.w.finish(status, exit_code, error)


class _NoTarget:
    bytes_out = bytes_in = 0


def _dumps(v):
    return None if v is None else json.dumps(v, separators=(",", ":"))


def progress_of(s) -> dict:
    causes = sorted(((n, text) for n, text in s.causes.values()), key=lambda x: -x[0])
    return {"causes": [[text, n] for n, text in causes[:20]], "findings": len(s.findings),
            "unconfirmed": len(s.unconfirmed), "restarts": s.restarts, "cases": s.cases}


# --- back ---------------------------------------------------------------------------------------

def recorded_findings(db, run_id) -> list[tuple[int, str, dict]]:
    """(n, status, the finding as fuzz/resume.py wrote it), in the order found."""
    out = []
    for row in db.query("SELECT n, status, data FROM findings WHERE run = ? ORDER BY n", (run_id,)):
        n, status, data = typed(db, f"run {run_id} finding", row, (("n", INT), ("status", STR),
                                                                    ("data", STR)))
        d = json_value(db, data, f"run {run_id} finding {n}")
        if not isinstance(d, dict):
            raise DBError(f"{db.path}: run {run_id} finding {n} holds no finding")
        out.append((n, status, d))
    return out


def export(db, run_id) -> dict:
    """The campaign as `fuzz --json` reports it."""
    row = db.query("SELECT kind, summary FROM runs WHERE id = ?", (run_id,))
    if not row:
        raise DBError(f"{db.path}: no run {run_id}")
    if row[0][0] != "fuzz":
        raise DBError(f"{db.path}: run {run_id} is a {row[0][0]} run, not a fuzz campaign")
    out = json_value(db, row[0][1], f"run {run_id} summary") or {}
    if not isinstance(out, dict):
        raise DBError(f"{db.path}: run {run_id} summary is not an object")
    from .read import findings as read_findings
    found = []
    for f in read_findings(db, run_id, limit=10 ** 9):
        if f["status"] != "confirmed":
            continue
        d = json_value(db, db.query("SELECT data FROM findings WHERE run = ? AND n = ?",
                                    (run_id, f["n"]))[0][0], f"run {run_id} finding {f['n']}") or {}
        found.append({"rule": f["rule"], "detail": f["detail"], "count": f["count"], "case": f["case"],
                      "input_hex": f["input"].hex(" "), "length": len(f["input"]),
                      "original_length": d.get("original_length") if isinstance(d, dict) else None,
                      "file": f["file"], "replay": f["replay"]})
    out["findings"] = found
    return out
