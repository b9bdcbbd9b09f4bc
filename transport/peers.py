"""The process on this host behind a target, where there is one (Linux): the holder of a
pseudo-terminal's master side, or the owner of a loopback TCP port's listening socket.

A target served on this host (our board on a pty, a module on 127.0.0.1) waits for the same
CPUs as the harness: `transport.stall` watches its waits for a CPU so that a late answer or a
silence it caused is not blamed on it. Found by reading /proc once when a target is opened
(tens of ms); elsewhere, or when nothing is found, nothing is watched.
"""
from __future__ import annotations

import os


def pty_owner(path: str) -> int | None:
    """The process holding the master side of the pseudo-terminal `path` (/dev/pts/N)."""
    try:
        real = os.path.realpath(path)
    except OSError:
        return None
    if not real.startswith("/dev/pts/"):
        return None
    index = real.rsplit("/", 1)[1]

    def serves(pid, fd, link):
        return link.endswith("ptmx") and _tty_index(pid, fd) == index
    return _find(serves)


def port_owner(port: int) -> int | None:
    """The process listening on TCP `port` of this host (IPv4 or IPv6)."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                next(f, None)
                for line in f:
                    cols = line.split()
                    if len(cols) > 9 and cols[3] == "0A" and int(cols[1].rsplit(":", 1)[1], 16) == port:
                        inodes.add(f"socket:[{cols[9]}]")
        except (OSError, ValueError, IndexError):
            continue
    if not inodes:
        return None
    return _find(lambda pid, fd, link: link in inodes)


def _tty_index(pid, fd):
    try:
        with open(f"/proc/{pid}/fdinfo/{fd}") as f:
            for line in f:
                if line.startswith("tty-index:"):
                    return line.split()[1]
    except OSError:
        pass
    return None


def started(pid: int) -> int | None:
    """When process `pid` started (clock ticks after boot), which tells it from a later process
    given the same pid; None if there is no such process."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return int(f.read().rsplit(b")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def _find(serves) -> int | None:
    """The first other process with a descriptor that `serves(pid, fd, link)`; None if it is
    this process (its stalls are the harness's own: looked at first, it is the cheap case) or
    none."""
    me = str(os.getpid())
    try:
        pids = [me] + [p for p in os.listdir("/proc") if p.isdigit() and p != me]
    except OSError:
        return None
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if serves(pid, fd, link):
                return None if pid == me else int(pid)
    return None
