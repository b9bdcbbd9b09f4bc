"""The shape of a run JSON (`check --json`) before `report`, `coverage` and `check --baseline`
read it: one declarative schema (spec/schema.py), so a wrong type anywhere is one error naming
its place (`cases[0].frames[0].sent: not hex`), exit 2, never a crash in the site.

Limits, far above what a real run reaches (a full drive, power or TCP run: 70-140 cases, at most
10 frames a case, about 120 KB): the file at most 16 MiB, 10,000 cases, 10,000 frames in a case
and 100,000 in the run, a frame's bytes 256 KiB each way, a detail 64 Ki characters.

Keys the schema does not know are accepted when plain (small and shallow, spec/schema.Plain):
a run written by a newer tool (one with more top-level keys) stays readable, and no page shows
such a key, so it carries nothing into the site. A writer that adds a key readers use adds it to
RUN here (`RUN.with_fields(deaths=List(...))`).
"""
from __future__ import annotations

from tetra_conformance.spec.revisions import NAMES as REVISIONS
from tetra_conformance.spec.schema import (Bool, FileInputError, Hex, Int, List, Num, Obj, Opt,
                                           Plain, SchemaError, Str, read_json_file)

from .case import FAIL, NONSTRICT, PASS, SKIPPED

MAX_FILE_BYTES = 16 << 20
MAX_CASES = 10_000
MAX_FRAMES_PER_CASE = 10_000
MAX_FRAMES = 100_000
MAX_FRAME_BYTES = 256 << 10
MAX_DETAIL = 64 << 10
MAX_MS = 1e9            # a time in ms: about 11 days
BOARDS = ("power", "drive", "tcp")
VERDICTS = (PASS, FAIL, NONSTRICT, SKIPPED)
STEPS = ("setup", "test", "restore")

NAME = Str(200, printable=True)          # an id, a command, a rule: one line, short
TEXT = Str(MAX_DETAIL)
MS = Opt(Num(0, MAX_MS))

FRAME = Obj({"sent": Hex(MAX_FRAME_BYTES), "received": Hex(MAX_FRAME_BYTES),
             "step": Str(choices=STEPS), "command": Opt(NAME),
             "pieces": List(Int(0, MAX_FRAME_BYTES), 10_000), "t": Opt(Num(-MAX_MS, MAX_MS)),
             "first_byte_ms": MS, "last_byte_ms": MS, "max_gap_ms": MS})
SITE = Str(1000, printable=True)          # a crash site: one line (transport.supervisor)
FAILURE = Obj({"rule": Opt(NAME), "step": Opt(Str(choices=STEPS)), "command": Opt(NAME),
               "frame": Opt(Int(0, MAX_FRAMES_PER_CASE)), "expected": Opt(TEXT),
               "cause": Opt(TEXT), "death": Opt(SITE), "death_text": Opt(TEXT),
               "crash_report": Bool()})
CASE = Obj({"id": NAME, "title": TEXT, "section": NAME, "level": NAME, "board": Opt(NAME),
            "command": Opt(NAME), "motion": Bool(), "revisions": List(NAME, 100),
            "verdict": Str(choices=VERDICTS), "detail": TEXT, "failure": Opt(FAILURE),
            "setting": NAME, "seconds": Num(0, MAX_MS), "death": Opt(SITE),
            "frames": List(FRAME, MAX_FRAMES_PER_CASE)}, required=("id", "verdict"))
COUNT = Int(0, MAX_CASES)
# how the target went away during a case (transport.supervisor.Death.to_json)
REPORT = Obj({"kind": NAME, "error": TEXT, "file": Opt(Str(4096, printable=True)),
              "line": Opt(Int(0)), "function": Opt(Str(1000, printable=True)), "site": SITE,
              "text": TEXT})
DEATH = Obj({"case": Opt(NAME), "how": NAME, "text": TEXT, "site": SITE, "report": Opt(REPORT),
             "exit_status": Opt(Int()), "signal": Opt(NAME), "recovered": Bool(),
             "restarted": Bool(), "silent_s": Opt(Num(0, MAX_MS)), "stderr_tail": TEXT,
             "stdout_tail": TEXT}, required=("how", "text", "site"))
RUN = Obj({"tool": NAME, "created": NAME, "started": NAME, "board": Str(choices=BOARDS),
           "target": Str(1000, printable=True), "revision": Str(choices=REVISIONS),
           "profile": Str(1000, printable=True), "faults": List(NAME, 100), "label": Opt(TEXT),
           "tool_version": NAME,
           "limits": Obj({"response_timeout_ms": Opt(Num(0, MAX_MS)),
                          "inter_byte_timeout_ms": Opt(Num(0, MAX_MS))}),
           "bytes": Obj({"sent": Int(0), "received": Int(0)}), "restored": Plain(),
           "restore_warnings": List(TEXT), "restore_frames": List(FRAME, MAX_FRAMES_PER_CASE),
           "duration_s": Opt(Num(0, MAX_MS)), "deaths": List(DEATH, MAX_CASES),
           "target_cmd": Str(10_000), "restart_cmd": Str(10_000),
           "summary": Obj({v: COUNT for v in VERDICTS}),
           "cases": List(CASE, MAX_CASES)}, required=("cases",))


def check_run(data) -> dict:
    """-> data when it has a run's shape; SchemaError at the first wrong place otherwise."""
    RUN.check(data, "")
    seen = set()
    for i, c in enumerate(data["cases"]):
        if c["id"] in seen:
            raise SchemaError(f"cases[{i}].id", f"{c['id']!r} again (a run has each case once)")
        seen.add(c["id"])
    total = sum(len(c.get("frames") or ()) for c in data["cases"])
    if total > MAX_FRAMES:
        raise SchemaError("cases", f"{total} frames in all, more than {MAX_FRAMES}")
    return data


class _RunSpec:
    def check(self, v, path):
        return check_run(v)


def load_run(path) -> dict:
    """The run JSON at `path`, checked; FileInputError (one line, the place named) otherwise."""
    return read_json_file(path, "`tetra-conform check --json` report", _RunSpec(), MAX_FILE_BYTES)


__all__ = ["FileInputError", "RUN", "check_run", "load_run"]
