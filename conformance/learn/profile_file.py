"""Turn findings into a profile file: start from the closest named profile, hold only what
differs, and say for every setting what showed it.

A learned setting the base profile has no key for (this build's profiles predate it) is not
written: it is listed as not determined with that reason, so a file never carries a key that
`load_profile` would not read.
"""
from __future__ import annotations

import json
import textwrap
from dataclasses import dataclass, field
from datetime import datetime, timezone

from tetra_conformance.spec import default_profile, load_profile, serial_grammar
from tetra_conformance.spec.command import BinaryReply

from .findings import Finding

MISSING = object()
NO_SUCH_SETTING = "not determined: this build's profiles have no such setting"
CONFLICT_COST = 10   # a base entry the device lacks cannot be removed by a file laid over it
HEX_KEYS = {"aa_idle_error", "aa_idle_status"}
TIMEOUT_TOLERANCE_MS = 5  # the inter-byte bisection's promise


def named_profiles() -> dict:
    """The built-in profiles by name, default first (only `default` before named profiles)."""
    try:
        from tetra_conformance.spec.profile import builtin_names
    except ImportError:
        return {"default": default_profile()}
    return {n: load_profile(n) for n in builtin_names()}


def base_value(profile, path):
    """What `profile` says at `path`, in the form a finding holds; MISSING if it has no key."""
    board = path[0]
    if len(path) == 2 and path[1] in ("parameters", "conveyor_parameters"):
        if path[1] not in profile.board(board):
            return MISSING
        return {i: p.default for i, p in profile.table(board, path[1]).items()}
    if len(path) == 3 and path[1] == "binary_words":
        words = profile.board(board).get("binary_words")
        if words is None and board != "power":
            return MISSING
        if words and path[2] in words:
            return int(words[path[2]])
        g = serial_grammar(profile.revision, profile)
        cmd = g.commands[board].get(path[2])
        return g.word_count(cmd) if cmd is not None and isinstance(cmd.reply, BinaryReply) else MISSING
    node = profile.data
    for part in path:
        if not isinstance(node, dict) or part not in node:
            return MISSING
        node = node[part]
    return node


@dataclass
class Comparison:
    base: str
    differing: list = field(default_factory=list)   # findings whose value differs from the base
    same: list = field(default_factory=list)
    unsupported: list = field(default_factory=list)  # the base has no such key
    params: dict = field(default_factory=dict)       # path -> {id: value} entries to write
    conflicts: dict = field(default_factory=dict)    # path -> [ids the base has, the device lacks]

    @property
    def cost(self) -> int:
        n = len(self.differing) + sum(len(v) for v in self.params.values())
        return n + CONFLICT_COST * sum(len(v) for v in self.conflicts.values())


def compare(findings, name, profile) -> Comparison:
    c = Comparison(name)
    for f in findings:
        if not (f.setting and f.determined):
            continue
        have = base_value(profile, f.path)
        if have is MISSING:
            c.unsupported.append(f)
        elif isinstance(f.value, dict) and f.path[-1].endswith("parameters"):
            entries = {i: v for i, v in f.value.items() if have.get(i) != v}
            lacking = sorted(set(have) - set(f.value))
            if entries:
                c.params[f.path] = entries
            if lacking:
                c.conflicts[f.path] = lacking
        elif _same(have, f.value) or _within(f.path, have, f.value):
            c.same.append(f)
        else:
            c.differing.append(f)
    return c


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return sorted(map(str, a)) == sorted(map(str, b))
    return a == b and isinstance(a, bool) == isinstance(b, bool)  # True is not 1 here


def _within(path, a, b) -> bool:
    """Timeouts are measured: one within the probe's tolerance of the base's is the base's."""
    if not (isinstance(a, int) and isinstance(b, int)):
        return False
    if path[-1] == "partial_request_ms":  # timed on the client's side of a socket: a loaded
        return -25 <= b - a <= max(250, a // 2)  # machine only adds to what is measured
    return path[-1].endswith("_timeout_ms") and abs(a - b) <= TIMEOUT_TOLERANCE_MS


def closest_base(findings, profiles: dict | None = None) -> tuple[str, dict]:
    """The named profile needing the fewest lines (ties: the earlier name, `default` first)."""
    profiles = profiles or named_profiles()
    comps = {n: compare(findings, n, p) for n, p in profiles.items()}
    best = min(comps, key=lambda n: (comps[n].cost, list(comps).index(n)))
    return best, comps


# --- TOML -----------------------------------------------------------------------------------

def toml_value(key, v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return f"0x{v:02X}" if key in HEX_KEYS else str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(key, x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(k, x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML for {v!r}")


def _comment(text: str, indent: str = "") -> list[str]:
    return [indent + "# " + line for line in textwrap.wrap(text, 96 - len(indent),
                                                           break_long_words=False,
                                                           break_on_hyphens=False)] or ["#"]


def _evidence_lines(f: Finding) -> list[str]:
    out = _comment(f.evidence)
    if f.ruled_out:
        out += _comment("ruled out: " + ", ".join(map(str, f.ruled_out)))
    if f.confidence not in ("high", "-"):
        out += _comment(f"confidence: {f.confidence}")
    return out


def param_entry(profile, board, table, pid, value) -> tuple[dict, str]:
    """The inline table for one parameter the device reads back, and a note on its range."""
    known = profile.table(board, table).get(pid)
    raw = profile.board(board).get(table, {}).get(str(pid)) or profile.board(board).get(table, {}).get(pid)
    if known is None and raw:  # gated off in the base (drive parameter 6 "unknown")
        known_min, known_max, name = int(raw["min"]), int(raw["max"]), raw.get("name", f"{table} {pid}")
    elif known is not None:
        known_min, known_max, name = known.min, known.max, known.name
    else:
        return ({"name": "unknown (learned: it reads back)", "min": value, "max": value,
                 "default": value, "uncertain": True},
                "range not determined (learning writes nothing): only the value read")
    lo, hi = min(known_min, value), max(known_max, value)
    note = "" if (lo, hi) == (known_min, known_max) else \
        f"range widened from {known_min}..{known_max} to hold the value read"
    return {"name": name, "min": lo, "max": hi, "default": value, "uncertain": True}, note


def render_profile(board: str, findings: list, target: str, profiles: dict | None = None,
                   command: str = "") -> tuple[str, str, dict, list]:
    """(TOML text, base name, comparisons by name, summary rows)."""
    profiles = profiles or named_profiles()
    base, comps = closest_base(findings, profiles)
    comp = comps[base]
    prof = profiles[base]
    undetermined = [f for f in findings if f.setting and not f.determined]
    unsupported = comp.unsupported
    obs = [f for f in findings if not f.setting]

    what = "TCP/IP module" if board == "tcp" else f"{board} board"
    head = [f"# Learned from the {what} at {target} by `tetra-conform profile learn`",
            f"# ({datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}{', ' + command if command else ''}).",
            "#"]
    head += _comment(f"It starts from the named profile {base!r}, the closest of "
                     + ", ".join(f"{n} ({c.cost} line{'s' if c.cost != 1 else ''})" for n, c in comps.items())
                     + ", and holds only what differs from it; each setting's comment gives the "
                       "request sent, the bytes that came back and what that rules out.")
    if undetermined or unsupported:
        head += ["#", "# Not determined (left to the base):"]
        for f in undetermined:
            head += _comment(f"{f.key}: not determined, because {f.reason}", "  ")
        for f in unsupported:
            head += _comment(f"{f.key}: {NO_SUCH_SETTING} (learned {f.value!r}: {f.evidence})", "  ")
    for path, ids in comp.conflicts.items():
        head += ["#"] + _comment(f"{'.'.join(path)}: the device refuses ID(s) {', '.join(map(str, ids))}, "
                                 f"which {base!r} has; a file laid over a base cannot remove a "
                                 f"table entry, so `check` will try them")
    if obs:
        head += ["#", "# Observed (not settings):"]
        for f in obs:
            head += _comment(f"{f.key} = {json.dumps(f.value)}: {f.evidence}", "  ")
    lines = head + ["", f"base = {json.dumps(base)}", f"name = {json.dumps('learned-' + board)}"]

    # group what differs by TOML table
    sections: dict = {}
    for f in comp.differing:
        table, key = (f.path[0],) if len(f.path) == 2 else f.path[:-1], f.path[-1]
        sections.setdefault(table, []).append((key, f))
    for path, entries in comp.params.items():
        src = next(f for f in findings if f.path == path)
        had = base_value(prof, path)
        rows = sections.setdefault(path, [])
        for n, (pid, v) in enumerate(sorted(entries.items())):
            entry, note = param_entry(prof, path[0], path[1], pid, v)
            ev = f"{path[1]} {pid} reads back {v}" + \
                (f" ({base!r}: {had[pid]})" if pid in had else f" (not in {base!r})") + \
                (f"; {note}" if note else "") + (f". {src.evidence}" if n == 0 else "")
            rows.append((str(pid), Finding(path + (pid,), entry, ev)))
    for table in sorted(sections, key=lambda t: (len(t), t)):
        lines += ["", f"[{'.'.join(table)}]"]
        for key, f in sections[table]:
            lines += _evidence_lines(f)
            lines.append(f"{key} = {toml_value(key, f.value)}")
    text = "\n".join(lines) + "\n"
    return text, base, comps, summary_rows(findings, comp)


def summary_rows(findings, comp: Comparison) -> list[dict]:
    differing = {id(f) for f in comp.differing}
    unsupported = {id(f) for f in comp.unsupported}
    rows = []
    for f in findings:
        if not f.determined:
            value, state = "not determined", f.reason
        elif id(f) in unsupported:
            value, state = _short(f.value), NO_SUCH_SETTING
        elif not f.setting:
            value, state = _short(f.value, f.path[-1]), "observed"
        elif f.path in comp.params or f.path in comp.conflicts:
            value = _short(f.value)
            state = f"differs from {comp.base}: " + ", ".join(
                [f"{k}={v}" for k, v in comp.params.get(f.path, {}).items()][:6]
                + [f"lacks {i}" for i in comp.conflicts.get(f.path, [])])
        else:
            value = _short(f.value, f.path[-1])
            state = f"differs from {comp.base}" if id(f) in differing else f"as {comp.base}"
        rows.append({"setting": f.key, "value": value, "evidence": f.evidence, "state": state,
                     "confidence": f.confidence, "determined": f.determined})
    return rows


def _short(v, key="") -> str:
    if isinstance(v, dict) and len(v) > 6:
        items = list(v.items())
        return "{" + ", ".join(f"{k}: {x}" for k, x in items[:6]) + f", ... {len(v)} in all}}"
    if isinstance(v, int) and not isinstance(v, bool):
        return toml_value(key, v)
    return json.dumps(v) if not isinstance(v, str) else v
