"""Check a finding file before `fuzz --replay` trusts it: a file is input like any other, and a
pause of 1e9 s (or NaN) in it would make the replay wait forever. One error names the file and
the place in it (`input.chunks[2].pause_s`)."""
from __future__ import annotations

import math
from pathlib import Path

from tetra_conformance.spec import untrusted_json

MAX_FILE_BYTES = 16 * 1024 * 1024
MAX_CHUNKS = 10_000
MAX_INPUT_BYTES = 1 << 20
MAX_PAUSE_S = 60.0         # a board's longest timeout (parameter 30: 60000 ms)
MAX_TOTAL_PAUSE_S = 300.0
BOARDS = ("power", "drive", "tcp")


class FindingFileError(ValueError):
    pass


def load_finding(path) -> dict:
    """-> the file's JSON object, checked; FindingFileError naming the place otherwise."""
    p = Path(path)
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise FindingFileError(f"{path}: not a finding file: larger than {MAX_FILE_BYTES} bytes")
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FindingFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FindingFileError(f"{path}: is a directory, not a finding file") from None
    except OSError as exc:
        raise FindingFileError(f"{path}: cannot read it: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise FindingFileError(f"{path}: not a finding file: byte {exc.start} is not UTF-8") from None
    try:
        data = untrusted_json.loads(text)  # (NaN reads as nan: refused below)
    except untrusted_json.JsonInputError as exc:
        raise FindingFileError(f"{path}: not a finding file{' (JSON)' if exc.syntax else ''}: "
                               f"{exc}") from None
    problem = check_finding(data)
    if problem:
        raise FindingFileError(f"{path}: not a finding file: {problem}")
    return data


def check_finding(data) -> str | None:
    """-> what is wrong with a finding's JSON object, with its place; None when it can be replayed."""
    if not isinstance(data, dict):
        return f"expected an object, got {_what(data)}"
    if data.get("board") not in BOARDS:
        return f"board: expected one of {', '.join(BOARDS)}, got {_what(data.get('board'))}"
    rule = data.get("rule")
    if not isinstance(rule, str) or not rule.isprintable() or len(rule) > 80:
        return f"rule: expected a rule name (printable, at most 80 characters), got {_what(rule)}"
    if data.get("revision") is not None and not isinstance(data["revision"], str):
        return f"revision: expected a string, got {_what(data['revision'])}"
    faults = data.get("faults") or []
    if not isinstance(faults, list) or not all(isinstance(f, str) for f in faults):
        return f"faults: expected a list of strings, got {_what(faults)}"
    inp = data.get("input")
    if not isinstance(inp, dict):
        return f"input: expected an object, got {_what(inp)}"
    if not isinstance(inp.get("kind"), str):
        return f"input.kind: expected a string, got {_what(inp.get('kind'))}"
    if inp.get("base") is not None and not isinstance(inp["base"], str):
        return f"input.base: expected a string, got {_what(inp['base'])}"
    notes = inp.get("notes", [])
    if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
        return f"input.notes: expected a list of strings, got {_what(notes)}"
    chunks = inp.get("chunks")
    if not isinstance(chunks, list):  # empty: an end-of-campaign check (the watchdog) that needs no input
        return f"input.chunks: expected a list of {{hex, pause_s}}, got {_what(chunks)}"
    if len(chunks) > MAX_CHUNKS:
        return f"input.chunks: {len(chunks)} pieces, more than {MAX_CHUNKS}"
    size, total = 0, 0.0
    for i, c in enumerate(chunks):
        where = f"input.chunks[{i}]"
        if not isinstance(c, dict):
            return f"{where}: expected an object {{hex, pause_s}}, got {_what(c)}"
        h = c.get("hex")
        if not isinstance(h, str):
            return f"{where}.hex: expected a string of hex bytes, got {_what(h)}"
        try:
            size += len(bytes.fromhex(h))
        except ValueError:
            return f"{where}.hex: {_what(h)} is not hex bytes"
        if size > MAX_INPUT_BYTES:
            return f"{where}: the input passes {MAX_INPUT_BYTES} bytes"
        p = c.get("pause_s")
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) \
                or not 0 <= p <= MAX_PAUSE_S:
            return f"{where}.pause_s: expected seconds from 0 to {MAX_PAUSE_S:g}, got {_what(p)}"
        total += p
        if total > MAX_TOTAL_PAUSE_S:
            return f"{where}.pause_s: the pauses add up past {MAX_TOTAL_PAUSE_S:g} s"
    return None


def _what(v):
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."
