"""Links to a device under test: a serial port (any pyserial URL or device) or a TCP socket.

A link sends bytes, collects what comes back until a frame completes or the time runs out, and
records every exchange (hex, timings) for the report. It is the only place the suite does I/O.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage
from tetra_conformance.transport import (WRITE_ALONE, Babbling, SerialStream, TcpStream,
                                         TransportError, reattach, write_reading)
from tetra_conformance.transport.stall import monitor, on_this_host, silence_deadline

__all__ = ["Babbling", "Exchange", "Link", "LinkError", "SerialLink", "TcpLink"]


@dataclass
class Exchange:
    sent: bytes
    received: bytes
    t_sent: float            # seconds since the run started
    first_byte: float | None  # seconds after sending
    last_byte: float | None
    max_gap: float = 0.0      # longest silence between two received pieces
    step: str = "test"        # setup | test | restore: what the case was doing
    command: str | None = None  # the command asked (a binary answer names none itself)
    pieces: tuple = ()        # lengths of the pieces `sent` was written in, when more than one
    # the time this host kept the harness (or our target on it) from running while it waited
    # (transport/stall.py), and how long it listened after the last write: a timing judgement
    # of this exchange that the stall could explain is judged again
    host_stall: float = 0.0
    waited: float = 0.0
    stall_to_first: float = 0.0   # the part of host_stall before the first byte came
    target_stall: float = 0.0     # the part that may have kept the target from answering too
    gap_stall: float = 0.0        # the part inside the longest gap between two pieces received

    def to_json(self):
        return {"sent": self.sent.hex(" "), "received": self.received.hex(" "),
                "step": self.step, "command": self.command,
                **({"pieces": list(self.pieces)} if self.pieces else {}),
                "t": round(self.t_sent, 6),
                "first_byte_ms": None if self.first_byte is None else round(self.first_byte * 1e3, 3),
                "last_byte_ms": None if self.last_byte is None else round(self.last_byte * 1e3, 3),
                "max_gap_ms": round(self.max_gap * 1e3, 3),
                "host_stall_ms": round(self.host_stall * 1e3, 1)}


class LinkError(OSError):
    pass


class Link:
    def __init__(self):
        self.t0 = time.monotonic()
        self.log: list[Exchange] = []
        self.bytes_sent = self.bytes_received = 0
        # Time the protocol made us wait (silences judged, pauses a case asked for): what a run
        # at line rate cannot save. `silence_window` is the profile's response timeout.
        self.required_wait = 0.0
        self.silence_window = 0.1
        self.step = "test"    # tags each exchange (Context.setup, the restores set it)
        self._ahead: list[bytes] = []
        self._ahead_mark = None  # (transport.stall) when the first piece written ahead went out
        self.stalls = monitor()
        self.local = True     # the target shares this host (subclasses say where it is)

    def write_ahead(self, data: bytes):
        """Write the first piece(s) of a request now; the next exchange records them as part of
        what it sent (a split request's report shows all of it)."""
        if not self._ahead:
            self._ahead_mark = self.stalls.mark()
        self._write(data)
        self.bytes_sent += len(data)
        self._ahead.append(data)

    # subclasses set self.stream (a transport Stream) and give _decoder() and _count()
    stream = None

    def _write(self, data):
        self.stream.write(data)

    def _read(self, timeout):
        return self.stream.read(timeout)

    def _pending(self):
        return self.stream.pending()

    def close(self):
        self.stream.close()

    def exchange(self, data: bytes, timeout: float, frames: int = 1, quiet: float = 0.0,
                 expect_len: int | None = None, drain: bool = True) -> Exchange:
        """Send `data`; read until `frames` complete frames arrived (then `quiet` more seconds
        of silence), or `timeout` passes. `drain=False` when `data` continues a request already
        partly written (draining would stretch the gap past the inter-byte timeout).
        A silence is listened for longer by what the host stalled meanwhile (at most
        transport.stall.EXTEND times `timeout`), so that it is judged over time the target had;
        the exchange records the stalls beside its timing."""
        if drain:
            self.drain()
        dec = self._decoder()
        if expect_len and hasattr(dec, "expect"):
            dec.expect(expect_len)
        stalls = self.stalls
        m_start = stalls.mark()
        start = m_start.t
        early: list[bytes] = []  # what came back while a long request was still being written
        if data:
            if len(data) > WRITE_ALONE:
                write_reading(self.stream, data, early.append)
            else:
                self._write(data)
            self.bytes_sent += len(data)
        written = time.monotonic()
        m_first = gap_marks = None
        got = b""
        first = last = None
        gap = 0.0
        complete = 0
        deadline = start + timeout
        last_look = False
        while True:
            now = time.monotonic()
            if complete >= frames:
                if quiet <= 0 or now - (start + last) >= quiet:
                    break
                wait = min(deadline - now, quiet)
            else:
                wait = deadline - now
            if wait <= 0:
                if complete >= frames or last_look:
                    break
                later = silence_deadline(stalls, m_start, timeout, self.local)
                if later > deadline + 0.001:   # the host stalled the target meanwhile: go on
                    deadline = later
                    continue
                # one look at what came while this host kept us from reading: late, not none
                last_look, wait = True, 0.0
            chunk = early.pop(0) if early else self._read(wait)
            if not chunk:
                if complete >= frames or last_look:
                    break
                continue
            t = time.monotonic() - start
            m_piece = stalls.mark()
            if last is not None and t - last > gap:
                gap, gap_marks = t - last, (m_last, m_piece)
            if first is None:
                first, m_first = t, m_piece
            m_last = m_piece
            last = t
            got += chunk
            self.stream.count_answer(len(got), t, got)  # a target that never stops: Babbling
            complete += self._count(dec, chunk)
        m_end = stalls.mark()
        end = m_end.t
        if complete < frames:  # judged a silence: the protocol's timeout is the least to wait
            self.required_wait += min(end - start - (last or 0.0), self.silence_window)
        elif quiet > 0:
            self.required_wait += quiet
        self.bytes_received += len(got)
        ahead, self._ahead = self._ahead, []
        began = self._ahead_mark if ahead else m_start
        lost = stalls.between(began, m_end)
        ex = Exchange(b"".join(ahead) + data, got, start - self.t0, first, last, gap, self.step,
                      pieces=tuple(len(p) for p in ahead + [data]) if ahead else (),
                      host_stall=lost.total, waited=end - written,
                      stall_to_first=stalls.between(began, m_first).total if m_first else 0.0,
                      target_stall=lost.for_silence(self.local),
                      gap_stall=stalls.between(*gap_marks).total if gap_marks else 0.0)
        self.log.append(ex)
        return ex

    def drain(self, quiet: float = 0.0):
        """Throw away anything late from an earlier exchange: what is already waiting, and with
        `quiet` whatever more comes until that much silence. Bounded (transport): a target that
        keeps sending raises Babbling, which fails the case that asked."""
        self.stream.drain(quiet)

    def pause(self, seconds: float):
        """A wait a case needs (a watchdog to expire, wheels to turn): counted as required."""
        time.sleep(seconds)
        self.required_wait += seconds

    def mark(self) -> int:
        return len(self.log)


class SerialLink(Link):
    direction = "reply"

    def __init__(self, url: str):
        super().__init__()
        try:
            self.stream = SerialStream(url)
        except TransportError as exc:
            raise LinkError(str(exc)) from None
        self.url = url
        self.local = on_this_host(url)
        if self.local:
            self.stalls.watch_peer(url)   # our board's process, when it serves this pty

    def _decoder(self):
        return StreamDecoder("reply", max_frame_len=64)

    @staticmethod
    def _count(dec, chunk):
        return sum(1 for e in dec.feed(chunk) if not isinstance(e, FramingError))

    def reopen(self):
        self.stream.reopen()

    def reattach(self, address):
        """The target was started again at `address` (a new pty, a new port)."""
        try:
            self.stream, self.local = reattach(self.stream, address)
        except TransportError as exc:
            raise LinkError(str(exc)) from None
        self.url = address.url


class _TcpCounter:
    """Counts whole answers as spec.tcp_stream cuts them (framed, NAK, KILL's text)."""

    def __init__(self):
        self.framer = TcpFramer("response", max_len=1 << 20)

    def feed(self, chunk):
        return sum(1 for m in self.framer.feed(chunk) if isinstance(m, TcpMessage))


class TcpLink(Link):
    def __init__(self, host: str, port: int, watch_peer: bool = True):
        """watch_peer: look up the module's process on this host (once per target: a second
        connection to the same module skips it, it is not quick under load)."""
        super().__init__()
        try:
            self.stream = TcpStream(host, port)
        except TransportError as exc:
            raise LinkError(str(exc)) from None
        self.addr = (host, port)
        self.local = on_this_host(host)
        if self.local and watch_peer:
            self.stalls.watch_peer(host, port)   # the module's process, when it is on this host

    def _decoder(self):
        return _TcpCounter()

    @staticmethod
    def _count(dec, chunk):
        return dec.feed(chunk)

    def _read(self, timeout):
        data = self.stream.read(timeout)
        if not data and self.stream.closed:
            time.sleep(min(timeout, 0.01))  # the peer closed; nothing more will come
        return data

    def reconnect(self):
        self.stream.reopen()

    def reattach(self, address):
        """The target was started again at `address` (a new port)."""
        self.addr = (address.host, address.port)
        try:
            self.stream, self.local = reattach(self.stream, address)
        except TransportError as exc:
            raise LinkError(str(exc)) from None
