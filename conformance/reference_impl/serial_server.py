"""Serve a board model on a pseudo-terminal or any pyserial port (the I/O edge; the model is
sans-I/O). The server owns the clock (time.monotonic) and hands it to the model on every call.

A pty is served with the server holding only the master side: when the host closes the slave,
reads fail with EIO, which is how the server sees a reopen (the `hang-after-garbage` fault ends
there, as a real board is reset by its host reopening the port and toggling DTR).
"""
from __future__ import annotations

import errno
import os
import queue
import select
import threading
import time
import tty

import serial

from tetra_conformance.spec.framing import BAUD, BYTE_TIME

from .drive_board import DriveBoard
from .power_board import PowerBoard
from .pty_queues import LinkSample, PtyQueues

PACE_CHUNK = 12  # bytes per paced write, about 1 ms at 115200 baud
LOOK_EVERY = 0.02  # s: while watching the link, the longest wait between looks at the input


def make_board(board: str, **kw):
    cls = {"power": PowerBoard, "drive": DriveBoard}.get(board)
    if cls is None:
        raise ValueError(f"no serial board called {board!r}")
    return cls(**kw)


class SerialServer:
    def __init__(self, model, line_rate: bool = False, clock=time.monotonic, observer=None):
        self.model = model
        self.line_rate = line_rate
        self.clock = clock
        self.observer = observer  # called with (time, direction, bytes) for every read and write
        self.stop = threading.Event()
        self._events: queue.Queue = queue.Queue()
        self._wake_r, self._wake_w = os.pipe()
        self.path: str | None = None
        self._watching = False                 # see watch_link
        self._queues: PtyQueues | None = None  # on a pty that can be counted
        self._quiet_since = clock()  # before the last look that found the input empty
        self.bytes_in = self.bytes_out = 0

    # --- control from outside -------------------------------------------------------------------

    def post_event(self, name: str, *args: str) -> None:
        """Thread-safe: an E-stop, bumper or charging event for the running board."""
        self._events.put((name, args))
        os.write(self._wake_w, b"e")

    def shutdown(self):
        self.stop.set()
        try:
            os.write(self._wake_w, b"s")
        except OSError:
            pass

    def _apply_events(self, report=None):
        while not self._events.empty():
            name, args = self._events.get()
            try:
                msg = self.model.event(name, *args)
            except (ValueError, TypeError) as exc:
                msg = f"error: {exc}"
            if report:
                report(msg)

    # --- what the link shows of the client's reads (clientcheck's rules of use) -----------------

    def watch_link(self) -> bool:
        """Hand the observer what the link shows at every read and write from now on
        (`observer(t, direction, data, link=LinkSample)`): on a pty the counts of both queues,
        on any link when the board last found its input empty. True where the client's input
        queue is counted (a pty that can be), else False. pty_queues.py says what the kernel
        shows and what it does not."""
        self._watching = True
        if self.path is None:
            return False
        queues = PtyQueues(self._master, self.path)
        if not queues.usable():
            return False
        self._queues = queues
        return True

    def _read_sample(self) -> LinkSample | None:
        if not self._watching:
            return None
        if self._queues is None:
            return LinkSample(quiet_since=self._quiet_since)
        n = self._queues.client_unread()
        return LinkSample(client_unread=n, quiet_since=self._quiet_since,
                          why_not=self._queues.why_not if n is None else None)

    def _write_sample(self) -> LinkSample | None:
        if not self._watching:
            return None
        if self._queues is None:
            return LinkSample(quiet_since=self._quiet_since)
        before = self.clock()
        n = self._queues.board_unread()
        if n == 0:
            self._quiet_since = before  # a look that found the input empty
        return LinkSample(board_unread=n, quiet_since=self._quiet_since)

    # --- pty ------------------------------------------------------------------------------------

    def open_pty(self) -> str:
        master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        os.close(slave)  # hold only the master: the host's close shows up as EIO
        os.set_blocking(master, False)  # a write that cannot go on must not outlast a shutdown
        self._master = master
        self._quiet_since = self.clock()  # nothing can have been sent before the pty existed
        return self.path

    def serve_pty(self, report=None):
        fd = self._master
        connected = False
        try:
            while not self.stop.is_set():
                timeout = self._timeout()
                if self._watching:
                    timeout = min(timeout, LOOK_EVERY)  # keeps quiet_since close to an arrival
                look = self.clock()
                try:
                    r, _, _ = select.select([fd, self._wake_r], [], [], timeout)
                except InterruptedError:
                    continue
                if fd not in r:
                    self._quiet_since = look
                if self._wake_r in r:
                    os.read(self._wake_r, 64)
                    self._apply_events(report)
                if fd in r:
                    look = self.clock()
                    try:
                        data = os.read(fd, 4096)
                    except BlockingIOError:
                        continue
                    except OSError as exc:
                        if exc.errno != errno.EIO:
                            raise
                        self._quiet_since = look  # no client has the port open: nothing waits
                        if connected:
                            self.model.reopen(self.clock())
                            connected = False
                        self.stop.wait(0.005)  # no host has the port open
                        continue
                    connected = True
                    sample = self._read_sample()  # before anything is written after this read
                    if len(data) < 4096:
                        self._quiet_since = look  # this read emptied the input
                    self._received(data, sample)
                self._flush(lambda b: self._write_master(fd, b))
        finally:
            os.close(fd)
            self._queues = None

    def _write_master(self, fd, data):
        """All of `data` to the pty, unless the server is shut down first: a host that stopped
        reading (it is blocked writing to us) must not keep a stopping board alive."""
        while data and not self.stop.is_set():
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                select.select([], [fd], [], 0.1)  # (a shutdown is seen within 0.1 s)
                continue
            except OSError as exc:
                if exc.errno != errno.EIO:  # no host has the port open: what it missed is lost
                    raise
                return
            data = data[n:]

    # --- any pyserial port ------------------------------------------------------------------------

    def serve_port(self, url: str, report=None):
        port = serial.serial_for_url(url, baudrate=BAUD, timeout=0.005, write_timeout=2)
        try:
            while not self.stop.is_set():
                self._apply_events(report)
                port.timeout = min(0.005, self._timeout())
                look = self.clock()
                data = port.read(max(1, port.in_waiting))
                if data:
                    self._received(data, self._read_sample())
                else:
                    self._quiet_since = look  # the read found nothing for its whole timeout
                self._flush(port.write)
        finally:
            port.close()

    # --- shared -----------------------------------------------------------------------------------

    def _timeout(self):
        deadline = self.model.next_deadline()
        if deadline is None:
            return 0.05
        return max(0.0, min(0.05, deadline - self.clock()))

    def _received(self, data, sample=None):
        now = self.clock()
        self.bytes_in += len(data)
        if self.observer:
            self._observe(now, "rx", data, sample)
        self.model.receive(data, now)

    def _observe(self, now, direction, data, sample):
        if sample is None:
            self.observer(now, direction, data)
        else:  # only an observer that asked for them (watch_link) gets the link's counts
            self.observer(now, direction, data, link=sample)

    def _flush(self, write):
        out = self.model.poll(self.clock())
        if not out:
            return
        self.bytes_out += len(out)
        sample = self._write_sample() if self.observer else None  # before the write: what had arrived unread
        if self.observer and sample is None:
            self._observe(self.clock(), "tx", out, None)
        began = self.clock()
        self._write_out(write, out)
        if sample is not None:
            # A link watcher hears of a write once it is done, stamped then: a board held up
            # between deciding to answer and writing (a CPU or GIL wait under load) answered
            # late, and clientcheck's rules must see it late (link_evidence.py).
            self._observe(self.clock(), "tx", out, sample._replace(write_began=began))

    def _write_out(self, write, out):
        if not self.line_rate:
            write(out)
            return
        # Pace at 115200 8N1: a byte leaves no sooner than its wire time allows. Pieces of about
        # a millisecond of wire time, and a sleep (not a spin) between them: a spinning thread
        # holds the GIL and starves an in-process reader until the whole answer is out.
        start = time.monotonic()
        for i in range(0, len(out), PACE_CHUNK):
            piece = out[i:i + PACE_CHUNK]
            ahead = start + (i + len(piece)) * BYTE_TIME - time.monotonic()  # its last stop bit
            if ahead > 0:
                time.sleep(ahead)
            write(piece)


def start_pty_board(board: str, *, line_rate=False, observer=None, clock=time.monotonic,
                    watch_link=False, **model_kw) -> SerialServer:
    """Start a reference board on a new pty in a background thread; returns the server
    (its `.path` is the port to open). Call `.shutdown()` when done. watch_link: hand the
    observer what the pty shows (SerialServer.watch_link)."""
    model_kw.setdefault("now", clock())
    server = SerialServer(make_board(board, **model_kw), line_rate=line_rate, observer=observer,
                          clock=clock)
    server.open_pty()
    if watch_link:
        server.watch_link()
    server.thread = threading.Thread(target=server.serve_pty, daemon=True, name=f"{board}-board")
    server.thread.start()
    return server
