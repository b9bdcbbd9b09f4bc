"""`check/fuzz --web`: the pages served by a process of their own (`tetra-conform web`), so
the page never takes the run's CPU or its GIL (a reference board shares the run's process),
reading what the run writes. It ends with the run, also when the run is killed."""
from __future__ import annotations

import os
import select
import subprocess
import sys
import tempfile
import time

from .server import WebError

START_S = 30.0

__all__ = ["WebError", "start_child", "stop_child"]


def start_child(db_path, host, port):
    """-> (process, base URL) once it listens."""
    # its stderr goes to a file, read only if it does not start: a pipe nobody reads would
    # stop it once full
    errors = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(
        [sys.executable, "-m", "tetra_conformance", "web", "--db", str(db_path), "--listen",
         f"{host}:{port}", "--parent", str(os.getpid())],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=errors, text=True)
    proc.errors = errors
    deadline = time.monotonic() + START_S
    line = ""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if ready:
            line = proc.stdout.readline().strip()
            break
        if proc.poll() is not None:
            break
    if not line.startswith("serving "):
        err = ""
        try:
            proc.wait(5 if not line else 0.1)   # (its stdout ended: it is exiting)
        except subprocess.TimeoutExpired:
            pass
        if proc.poll() is not None:
            errors.seek(0)
            err = errors.read().strip().splitlines()
            err = err[-1] if err else ""
        stop_child(proc)
        raise WebError(f"--web: the page server did not start: {err.removeprefix('error: ') or 'no word from it'}")
    return proc, line.split(" ", 1)[1].rstrip("/")


def stop_child(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    for f in (proc.stdout, getattr(proc, "errors", None)):
        if f:
            f.close()
