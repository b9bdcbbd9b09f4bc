"""What a campaign talks to. Each target writes an input's pieces (pausing after each as told)
and returns what came back as (seconds after the first write, bytes) pieces.

- ModelTarget: a reference board model in-process, sans-I/O, on a manual clock: time is
  simulated, so pauses and timeouts cost nothing (the fast path of a campaign).
- SerialTarget: any pyserial port or URL (our reference board's pty, a real board).
- TcpTarget: a socket to the module.
"""
from __future__ import annotations

import socket
import time

import serial

from tetra_conformance.spec.framing import STX_B
from tetra_conformance.spec.tcp_module import END_MARKER
from tetra_conformance.spec.tcp_stream import split_messages
from tetra_conformance.transport import (WRITE_ALONE, Babbling, SerialStream, TcpStream,
                                         TransportError, write_reading)

__all__ = ["Babbling", "ModelTarget", "SerialTarget", "SimClock", "TargetError", "TcpTarget"]


class SimClock:
    """A manual clock without ManualClock's lock: a ModelTarget is single-threaded."""
    __slots__ = ("now",)

    def __init__(self, start=1000.0):
        self.now = start

    def __call__(self):
        return self.now

    def advance(self, seconds):
        self.now += seconds
        return self.now


class TargetError(OSError):
    pass


class ModelTarget:
    simulated = True
    leftover = b""  # simulated listening always waits the whole window: nothing is left over
    closed = False

    def __init__(self, make_model):
        self._make = make_model
        self.clock = SimClock()
        self.model = make_model(self.clock())
        self.bytes_out = self.bytes_in = 0

    def exchange(self, chunks, listen_s):
        """Write the pieces; listen `listen_s` after the last one (simulated)."""
        clock = self.clock
        t0 = clock.now
        m = self.model
        got = []
        self.write_times = times = []
        for data, pause in chunks:
            times.append(clock.now - t0)
            m.receive(data, clock.now)
            self.bytes_out += len(data)
            if pause:  # (with no pause, the listening below collects it all in order)
                self._collect(got, clock.now + pause, t0)
        self._collect(got, clock.now + listen_s, t0)
        return got

    def _collect(self, got, until, t0):
        m, clock = self.model, self.clock
        out = m.poll(clock.now)
        if out:
            got.append((clock.now - t0, out))
            self.bytes_in += len(out)
        dl = m.next_deadline()
        while dl is not None and dl <= until:
            if dl > clock.now:
                clock.now = dl
            out = m.poll(dl)
            if out:
                got.append((clock.now - t0, out))
                self.bytes_in += len(out)
            dl = m.next_deadline()
        clock.now = until

    def wait(self, seconds):
        self.clock.advance(seconds)
        self.model.advance(self.clock())

    def recover(self):
        """What a host does with a board that stopped answering: reopen the port."""
        self.model.reopen(self.clock())


    def close(self):
        pass


MAX_ALLOWANCE = 8 << 20    # the most an input of many requests may get back before it babbles


class _RealTarget:
    """A device over a transport stream (serial or TCP)."""
    simulated = False
    stream = None
    request_mark = STX_B       # one per request written: what an input may get back grows with it

    def _write(self, data):
        self.stream.write(data)

    def _read(self, timeout):
        return self.stream.read(timeout)

    def _drain(self):
        """Bytes that came after the previous exchange ended: late or extra answers. Bounded:
        a target that keeps sending raises Babbling (the campaign reports it and stops)."""
        return self.stream.drain()

    def recover(self):
        self.stream.reopen()

    def close(self):
        self.stream.close()

    def exchange(self, chunks, listen_s, frames_done=None, linger=0.0):
        """Write the pieces (pausing after each), then read until `frames_done(bytes)` says the
        answer is complete (and then `linger` seconds more of silence, for bytes that should
        not come) or `listen_s` of silence after the last write passes."""
        self.leftover = self._drain()
        got = []
        t0 = time.monotonic()
        self.write_times = times = []
        asked = sum(data.count(self.request_mark) for data, _ in chunks)
        self._allowance = min(MAX_ALLOWANCE, self.stream.max_answer * max(1, asked))
        self._got_n = 0
        pending = b""
        for data, pause in chunks:
            # pieces with no pause between them go out as one write: two writes back to back
            # may reach the device as one read or two, and a finding must replay the same way
            times.append(time.monotonic() - t0)
            pending += data
            if not pause:
                continue
            self._send(pending, got, t0)
            pending = b""
            self._read_for(got, t0, time.monotonic() + pause, None)
        if pending:
            self._send(pending, got, t0)
        # many requests in one input: answers may come on after the last write for as long as
        # the target takes to work through them, so listen until listen_s pass in silence
        self._silence = listen_s if asked > 1 else None
        self._read_for(got, t0, time.monotonic() + listen_s, frames_done, linger)
        return got

    def _send(self, data, got, t0):
        """Write `data`, taking what comes back meanwhile (transport.write_reading): a board
        that answers each request as it reads must not block on us while we block on it."""
        if len(data) > WRITE_ALONE:
            write_reading(self.stream, data, lambda chunk: self._take(got, t0, chunk))
        else:
            self._write(data)
        self.bytes_out += len(data)

    def _read_for(self, got, t0, deadline, frames_done, linger=0.0):
        while True:
            now = time.monotonic()
            if now >= deadline or getattr(self, "closed", False):  # (nothing more can come)
                return
            # (asked only once what has come is read: it parses all of it each time)
            if frames_done is not None and got and not self.stream.pending() \
                    and frames_done(b"".join(d for _, d in got)):
                if linger <= 0:
                    return
                frames_done, deadline = None, min(deadline, now + linger)
                continue
            data = self._read(deadline - now)
            self._take(got, t0, data)
            if data and getattr(self, "_silence", None):
                deadline = max(deadline, time.monotonic() + self._silence)

    def _take(self, got, t0, data):
        if not data:
            return
        got.append((time.monotonic() - t0, data))
        self.bytes_in += len(data)
        self._got_n += len(data)
        if self._got_n > self._allowance:  # a babbler
            raise Babbling(self._got_n, time.monotonic() - t0, data[:32])

    def wait(self, seconds):
        time.sleep(seconds)


class SerialTarget(_RealTarget):
    def __init__(self, url, reference=None):
        try:
            self.stream = SerialStream(url)
        except TransportError as exc:
            raise TargetError(str(exc)) from None
        self.url = url
        self.reference = reference   # the in-process server when we started it
        self.bytes_out = self.bytes_in = 0

    def exchange(self, chunks, listen_s, frames_done=None):
        try:
            return super().exchange(chunks, listen_s, frames_done)
        except (TargetError, Babbling):
            raise
        except (serial.SerialException, OSError) as exc:  # a peer that hung up, a pulled cable
            raise TargetError(f"the link failed: {exc}") from None

    def recover(self):
        try:
            self.stream.reopen()
        except TransportError as exc:
            raise TargetError(str(exc)) from None

    def reattach(self, address):
        """The target was started again at `address` (a new pty or port)."""
        try:
            self.stream.close()
        except (OSError, serial.SerialException):
            pass
        try:
            self.stream = SerialStream(address.url)
        except TransportError as exc:
            raise TargetError(str(exc)) from None
        self.url = address.url


class TcpTarget(_RealTarget):
    request_mark = END_MARKER

    def __init__(self, host, port, reference=None):
        self.addr = (host, port)
        self.reference = reference
        self.bytes_out = self.bytes_in = 0
        try:
            self.stream = TcpStream(host, port)
        except TransportError as exc:
            raise TargetError(str(exc)) from None

    @property
    def closed(self):
        return self.stream.closed

    def recover(self):
        try:
            self.stream.reopen()
        except TransportError as exc:
            raise TargetError(str(exc)) from None

    def reattach(self, address):
        """The target was started again at `address` (a new port)."""
        try:
            self.stream.close()
        except OSError:
            pass
        self.addr = (address.host, address.port)
        try:
            self.stream = TcpStream(*self.addr)
        except TransportError as exc:
            raise TargetError(str(exc)) from None

    def connections(self, n, probe, timeout):
        """Open and close `n` connections one after another, then send `probe` on a new one and
        read until its answer ends or `timeout` after the connect passes (a new client waits
        from its connect). -> (what came back, why nothing could, or None). The campaign's
        own connection stays as it is."""
        for i in range(n):
            try:
                socket.create_connection(self.addr, timeout=3).close()
            except OSError as exc:
                return b"", f"connection {i + 1} of {n} refused ({exc.strerror or exc})"
        t0 = time.monotonic()
        try:
            s = socket.create_connection(self.addr, timeout=timeout)
        except OSError as exc:
            return b"", f"a new connection is refused ({exc.strerror or exc})"
        got = b""
        try:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.sendall(probe)
            self.bytes_out += len(probe)
            while not split_messages(got, "response"):
                left = t0 + timeout - time.monotonic()
                if left <= 0:
                    break
                s.settimeout(left)
                data = s.recv(4096)
                if not data:
                    break
                got += data
        except OSError:
            pass
        finally:
            s.close()
        self.bytes_in += len(got)
        return got, None
