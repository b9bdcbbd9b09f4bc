"""Check a finding file before `fuzz --replay` trusts it: a file is input like any other, and a
pause of 1e9 s (or NaN) in it would make the replay wait forever. One error names the file and
the place in it (`input.chunks[2].pause_s`)."""
from __future__ import annotations

import math

from tetra_conformance.spec.schema import (FileInputError, Hex, List, Obj, Opt, Plain, SchemaError,
                                           Spec, Str, read_json_file, what)

MAX_FILE_BYTES = 16 * 1024 * 1024
MAX_CHUNKS = 10_000
MAX_INPUT_BYTES = 1 << 20
MAX_PAUSE_S = 60.0         # a board's longest timeout (parameter 30: 60000 ms)
MAX_TOTAL_PAUSE_S = 300.0
BOARDS = ("power", "drive", "tcp")


class FindingFileError(ValueError):
    pass


class _Seconds(Spec):
    """A pause: finite seconds from 0 to MAX_PAUSE_S."""

    def check(self, v, path):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not 0 <= v <= MAX_PAUSE_S:
            raise SchemaError(path, f"expected seconds from 0 to {MAX_PAUSE_S:g}, got {what(v)}")
        return v


NAME = Str(80, printable=True)
EXTRA = Plain(6, max_text=3 * MAX_INPUT_BYTES)  # input_hex, written_hex, what came back
CHUNK = Obj({"hex": Hex(MAX_INPUT_BYTES), "pause_s": _Seconds()}, required=("hex", "pause_s"))
# an empty chunk list: an end-of-campaign check (the watchdog) that needs no input
INPUT = Obj({"kind": NAME, "base": Opt(Str(1000)), "notes": List(Str()),
             "chunks": List(CHUNK, MAX_CHUNKS)}, required=("kind", "chunks"), extra=EXTRA)
# how the target went away (a target-stopped finding): the replay compares its crash site
DEATH = Obj({"site": Str(1000, printable=True), "how": NAME}, extra=EXTRA)
FINDING = Obj({"board": Str(choices=BOARDS), "rule": NAME, "revision": Opt(NAME),
               "faults": Opt(List(NAME, 100)), "input": INPUT, "death": Opt(DEATH),
               "target_cmd": Opt(Str(10_000)), "restart_cmd": Opt(Str(10_000))},
              required=("board", "rule", "input"), extra=EXTRA)


def load_finding(path) -> dict:
    """-> the file's JSON object, checked; FindingFileError naming the place otherwise."""
    try:
        return read_json_file(path, "finding file", _Finding(), MAX_FILE_BYTES)
    except FileInputError as exc:
        raise FindingFileError(str(exc)) from None


class _Finding(Spec):
    """FINDING, and what adds up over the chunks: the input's size, the pauses' total."""

    def check(self, v, path):
        FINDING.check(v, path)
        size, total = 0, 0.0
        for i, c in enumerate(v["input"]["chunks"]):
            size += len(bytes.fromhex(c["hex"]))
            if size > MAX_INPUT_BYTES:
                raise SchemaError(f"input.chunks[{i}]", f"the input passes {MAX_INPUT_BYTES} bytes")
            total += c["pause_s"]
            if total > MAX_TOTAL_PAUSE_S:
                raise SchemaError(f"input.chunks[{i}].pause_s",
                                  f"the pauses add up past {MAX_TOTAL_PAUSE_S:g} s")
        return v


def check_finding(data) -> str | None:
    """-> what is wrong with a finding's JSON object, with its place; None when it can be replayed."""
    try:
        _Finding().check(data, "")
    except SchemaError as exc:
        return str(exc)
    return None
