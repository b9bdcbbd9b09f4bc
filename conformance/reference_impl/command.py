"""Our reference board or module as a program of its own: the command line that serves it
(`tetra-conform serve ...`), for a harness that starts it as it starts a vendor's build.

The TCP module runs so when a fault ends its process (null-param-crash, overflow-4096): a crash
in a thread would end the harness with it, and a real crash is what the harness must survive.
"""
from __future__ import annotations

import sys
from pathlib import Path


def reference_command(board: str, profile=None, revision=None, faults=(), state_dir=None,
                      port="{port}") -> list[str]:
    """`serve BOARD` with these settings: TCP on `port` (`{port}`: the supervisor's free port),
    a serial board on a new pty (it prints the path first)."""
    argv = [sys.executable, "-m", "tetra_conformance", "serve", board]
    argv += ["--port", str(port)] if board == "tcp" else ["--pty"]
    if revision:
        argv += ["--revision", revision]
    source = getattr(profile, "source", None)
    if source and Path(str(source)).is_file():   # (a profile made in memory cannot be passed on)
        argv += ["--profile", str(source)]
    for f in sorted(faults or ()):
        argv += ["--fault", f]
    if state_dir:
        argv += ["--state", str(state_dir)]
    return argv
