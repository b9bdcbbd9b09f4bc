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

from tetra_conformance.conformance.links import PortReader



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


class _RealTarget:
    simulated = False

    def exchange(self, chunks, listen_s, frames_done=None):
        """Write the pieces (pausing after each), then read until `frames_done(bytes)` says the
        answer is complete or `listen_s` of silence after the last write passes."""
        self.leftover = self._drain()
        got = []
        t0 = time.monotonic()
        self.write_times = times = []
        pending = b""
        for data, pause in chunks:
            # pieces with no pause between them go out as one write: two writes back to back
            # may reach the device as one read or two, and a finding must replay the same way
            times.append(time.monotonic() - t0)
            pending += data
            if not pause:
                continue
            self._write(pending)
            self.bytes_out += len(pending)
            pending = b""
            self._read_for(got, t0, time.monotonic() + pause, None)
        if pending:
            self._write(pending)
            self.bytes_out += len(pending)
        self._read_for(got, t0, time.monotonic() + listen_s, frames_done)
        return got

    def _read_for(self, got, t0, deadline, frames_done):
        while True:
            now = time.monotonic()
            if now >= deadline:
                return
            if frames_done is not None and got and frames_done(b"".join(d for _, d in got)):
                return
            data = self._read(deadline - now)
            if data:
                got.append((time.monotonic() - t0, data))
                self.bytes_in += len(data)

    def wait(self, seconds):
        time.sleep(seconds)


class SerialTarget(_RealTarget):
    def __init__(self, url, reference=None):
        try:
            self.port = serial.serial_for_url(url, baudrate=115200, timeout=0.01)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TargetError(f"cannot open {url}: {exc}") from None
        self.url = url
        self.reference = reference   # the in-process server when we started it
        self.bytes_out = self.bytes_in = 0
        self._reader = PortReader(self.port)

    def _write(self, data):
        self.port.write(data)
        self.port.flush()

    def _read(self, timeout):
        return self._reader(timeout)

    def _drain(self):
        """Bytes that came after the previous exchange ended: late or extra answers."""
        out = b""
        while self.port.in_waiting:
            out += self.port.read(self.port.in_waiting)
        return out

    def exchange(self, chunks, listen_s, frames_done=None):
        try:
            return super().exchange(chunks, listen_s, frames_done)
        except TargetError:
            raise
        except (serial.SerialException, OSError) as exc:  # a peer that hung up, a pulled cable
            raise TargetError(f"the link failed: {exc}") from None

    def recover(self):
        # a new port object, not close() and open(): pyserial's ports are io.RawIOBase, which
        # stays closed for flush() after a close (loop:// then fails "I/O operation on closed file")
        try:
            self.port.close()
            self.port = serial.serial_for_url(self.url, baudrate=115200, timeout=0.01)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TargetError(f"cannot reopen {self.url}: {exc}") from None
        self._reader = PortReader(self.port)

    def close(self):
        self.port.close()


class TcpTarget(_RealTarget):
    def __init__(self, host, port, reference=None):
        self.addr = (host, port)
        self.reference = reference
        self.bytes_out = self.bytes_in = 0
        self._connect()

    def _connect(self):
        try:
            self.sock = socket.create_connection(self.addr, timeout=3)
            # small writes back to back (an input, then its probe): Nagle would hold the second
            # until the first is acknowledged, 40 ms later
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            raise TargetError(f"cannot connect to {self.addr[0]}:{self.addr[1]}: "
                              f"{exc.strerror or exc}") from None
        self.closed = False

    def _write(self, data):
        if self.closed:
            return
        try:
            self.sock.sendall(data)
        except OSError:
            self.closed = True

    def _read(self, timeout):
        if self.closed:
            time.sleep(min(timeout, 0.005))
            return b""
        self.sock.settimeout(max(0.0005, timeout))
        try:
            data = self.sock.recv(65536)
        except (socket.timeout, BlockingIOError):
            return b""
        except OSError:
            data = b""
        if not data:
            self.closed = True
        return data

    def _drain(self):
        out = b""
        if self.closed:
            return out
        self.sock.setblocking(False)
        try:
            while True:
                data = self.sock.recv(65536)
                if not data:
                    self.closed = True
                    break
                out += data
        except (BlockingIOError, OSError):
            pass
        finally:
            self.sock.setblocking(True)
        return out

    def recover(self):
        try:
            self.sock.close()
        except OSError:
            pass
        self._connect()

    def close(self):
        self.sock.close()
