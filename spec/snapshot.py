"""The grammar at one revision as plain data: what `spec diff` compares, what `spec export
--format json` writes, and what a JSON "grammar file" holds.

This module uses only the grammar's stable surface (serial_grammar, tcp_module.COMMANDS,
each declaration's describe()), so `spec diff` can run it against an older checkout too.
"""
from __future__ import annotations

FORMAT = 1


def snapshot(revision: str | None = None) -> dict:
    from spec import serial_grammar
    from spec import tcp_module
    try:
        from spec.revisions import LATEST, NAMES
    except ImportError:  # a checkout from before revisions were a table
        from spec.command import ALL_REVISIONS as NAMES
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


if __name__ == "__main__":  # python -m spec.snapshot [REVISION]: used by `spec diff` on git refs
    import json
    import sys
    print(json.dumps(snapshot(sys.argv[1] if len(sys.argv) > 1 else None)))
