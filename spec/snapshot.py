"""The grammar at one revision as plain data: what `spec diff` compares, what `spec export
--format json` writes, and what a JSON "grammar file" holds.

This module uses only the grammar's stable surface (serial_grammar, tcp_module.COMMANDS,
each declaration's describe()), so `spec diff` can run it against an older checkout too.
"""
from __future__ import annotations

FORMAT = 1


def _grammar_module(name):
    """A module of this grammar: ours in-process, or a git ref's `spec/` loaded as a top-level
    package in `spec diff`'s subprocess (where this file's text runs as a script)."""
    import importlib
    package = __package__ or "spec"
    return importlib.import_module(f"{package}.{name}" if name else package)


def snapshot(revision: str | None = None) -> dict:
    serial_grammar = _grammar_module("").serial_grammar
    tcp_module = _grammar_module("tcp_module")
    try:
        revisions = _grammar_module("revisions")
        LATEST, NAMES = revisions.LATEST, revisions.NAMES
    except ImportError:  # a checkout from before revisions were a table
        NAMES = _grammar_module("command").ALL_REVISIONS
        LATEST = NAMES[-1]
    rev = revision or LATEST
    if rev not in NAMES:
        raise ValueError(f"unknown revision {rev!r}; this grammar knows {', '.join(NAMES)}")
    g = serial_grammar(rev)
    commands = {}
    for board in ("power", "drive"):
        for cmd in g.commands[board].values():  # every declared command, extensions included
            commands[f"{board}.{cmd.code}"] = _clean(cmd.describe())
    for cmd in tcp_module.COMMANDS:
        if rev in cmd.revisions:
            commands[f"tcp.{cmd.code}"] = _clean(cmd.describe())
    return {"format": FORMAT, "revision": rev, "revisions": list(NAMES), "commands": commands}


def _clean(d):
    d = dict(d)
    d.pop("revisions", None)  # which revisions hold it is the snapshot's business, not the command's
    return d


if __name__ == "__main__":  # python -m tetra_conformance.spec.snapshot [REVISION]: used by `spec diff` on git refs
    import json
    import sys
    print(json.dumps(snapshot(sys.argv[1] if len(sys.argv) > 1 else None)))
