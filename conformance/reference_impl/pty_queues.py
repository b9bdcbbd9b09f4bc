"""What a pty shows the board's side about the client's reads (Linux), for clientcheck's rules
of use. The board holds the master; the client has the slave open.

What the kernel offers, and what it does not (tried on Linux 6.x):
- The slave's input queue is one per terminal, so any descriptor of the slave counts it with
  FIONREAD: the answer bytes the client has not read yet. A fresh descriptor is opened for each
  count and closed at once: a descriptor held open would keep the slave open, and the master
  would never see the client close (EIO), which is how the server sees a reopen.
- FIONREAD on the master counts the request bytes that reached the board and are not read yet.
- TIOCOUTQ on the master is always 0 (a pty keeps no output queue of its own), and no ioctl,
  TIOCPKT status or EXTPROC report says when the slave read: packet mode tells the master of
  flushes, flow control and termios changes only. A slave read does wake the master's writers
  (epoll, EPOLLOUT edge-triggered), but so does the board's own write, and the wake-up says
  neither what was read nor, against a request's arrival, when: that would rest on the order
  epoll reports wake-ups in, which Linux does not promise. It is not used.
- Both counts miss bytes the kernel has not yet moved between the two sides (a kernel worker
  moves them, normally within microseconds): a count is never more than what was waiting, so a
  late move makes a check miss, never accuse.
- A client that opens the port exclusively (TIOCEXCL) makes a second descriptor fail (EBUSY):
  then its queue is not shown, and the report says so.
"""
from __future__ import annotations

import errno
import fcntl
import os
import struct
import termios
from typing import NamedTuple


class LinkSample(NamedTuple):
    """What the link showed at one read or write of the board; None where it cannot show it.

    client_unread: bytes waiting in the client's input queue right after the board read a piece
        (before the board wrote anything after it).
    board_unread: request bytes that had reached the board but were not read yet, right before
        the board wrote.
    quiet_since: the board's clock before its last look that found its input empty, before the
        piece was read: every byte of the piece arrived after it.
    why_not: why client_unread is None, where it could have been shown.
    write_began: the board's clock when it began a write (a sample of a write is handed over
        once the write is done, at the board's clock then).
    """
    client_unread: int | None = None
    board_unread: int | None = None
    quiet_since: float | None = None
    why_not: str | None = None
    write_began: float | None = None


def _count(fd: int) -> int:
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


class PtyQueues:
    def __init__(self, master_fd: int, slave_path: str):
        self.master_fd = master_fd
        self.slave_path = slave_path
        self.why_not: str | None = None   # why the latest client count failed

    def usable(self) -> bool:
        """Can this pty be counted at all (a descriptor of the slave opens, FIONREAD answers)?"""
        return self.client_unread() is not None and self.board_unread() is not None

    def client_unread(self) -> int | None:
        try:
            fd = os.open(self.slave_path, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            self.why_not = ("the client opened the port exclusively (TIOCEXCL), so its input "
                            "queue could not be counted" if exc.errno == errno.EBUSY else
                            f"the pty's slave could not be opened to count its input queue "
                            f"({exc.strerror})")
            return None
        try:
            return _count(fd)
        except OSError as exc:
            self.why_not = f"FIONREAD on the pty's slave failed ({exc.strerror})"
            return None
        finally:
            os.close(fd)

    def board_unread(self) -> int | None:
        try:
            return _count(self.master_fd)
        except OSError:
            return None
