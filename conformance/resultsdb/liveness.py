"""Is the process that wrote a `running` run still there? A run whose process is gone never
ended: it reads as `interrupted` (and `--resume` may continue it)."""
from __future__ import annotations

import os
import socket
import time

STALE_S = 300.0   # a run on another host with no write for this long reads as interrupted


def _start_time(pid: int) -> str | None:
    """The process's start (clock ticks after boot, /proc/PID/stat field 22): a pid the system
    gave to another process since is not the run's."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            stat = fh.read().decode("latin-1")
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19] if ")" in stat else None


def this_process() -> tuple[int, str, str | None]:
    pid = os.getpid()
    return pid, socket.gethostname(), _start_time(pid)


def alive(pid, host, pid_start, heartbeat) -> bool:
    if host != socket.gethostname():
        return heartbeat is not None and time.time() - float(heartbeat) < STALE_S
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass   # someone else's process: it exists
    start = _start_time(pid)
    return pid_start is None or start is None or start == pid_start


def effective_status(status, pid, host, pid_start, heartbeat) -> str:
    if status == "running" and not alive(pid, host, pid_start, heartbeat):
        return "interrupted"
    return str(status)
