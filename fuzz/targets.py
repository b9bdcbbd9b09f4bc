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
                                         TransportError, reattach, write_reading)
from tetra_conformance.transport.stall import Stall, monitor, on_this_host, silence_deadline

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
    waited = 0.0
    local = True
    stall = stall_to_first = Stall()   # simulated time: nothing stalls it
    gap_stalls = write_gaps = ()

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
    """A device over a transport stream (serial or TCP). Each exchange keeps how long this host
    stalled the harness (and a target process of ours on it) meanwhile (transport.stall):
    `stall` over the whole exchange, `stall_to_first` from the last write to the first byte,
    and `waited`, the s listened after the last write; a silence is listened for longer by the
    stall (at most transport.stall.EXTEND times the window)."""
    simulated = False
    stream = None
    request_mark = STX_B       # one per request written: what an input may get back grows with it
    waited = 0.0
    local = True    # shares this host's CPUs (transport.stall.on_this_host)
    stall = stall_to_first = Stall()
    gap_stalls = write_gaps = ()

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
        watch = monitor()
        m_start = watch.mark()
        got = []
        t0 = m_start.t
        self.write_times = times = []
        asked = sum(data.count(self.request_mark) for data, _ in chunks)
        self._allowance = min(MAX_ALLOWANCE, self.stream.max_answer * max(1, asked))
        self._got_n = 0
        self._piece_marks, self._watch = [], None
        self.write_gaps = gaps = []   # s between two writes of one input (its pauses, as they ran)
        pending, wrote = b"", None
        for data, pause in chunks:
            # pieces with no pause between them go out as one write: two writes back to back
            # may reach the device as one read or two, and a finding must replay the same way
            times.append(time.monotonic() - t0)
            pending += data
            if not pause:
                continue
            wrote = self._send(pending, got, t0, wrote, gaps)
            pending = b""
            self._read_for(got, t0, time.monotonic() + pause, None)
        if pending:
            self._send(pending, got, t0, wrote, gaps)
        m_written = watch.mark()
        n_before = len(got)
        # many requests in one input: answers may come on after the last write for as long as
        # the target takes to work through them, so listen until listen_s pass in silence
        self._silence = listen_s if asked > 1 else None
        try:
            self._read_for(got, t0, m_written.t + listen_s, frames_done, linger,
                           last_look=(watch, m_written, listen_s))
        finally:
            m_end = watch.mark()
            self.waited = m_end.t - m_written.t
            self.stall = watch.between(m_start, m_end)
            marks = self._piece_marks if len(got) > n_before else []
            self.stall_to_first = watch.between(m_written, marks[0][1]) if marks else Stall()
            # the stall inside each gap between two pieces of the answer: (gap s, stall s)
            self.gap_stalls = [(b[0] - a[0], watch.between(a[1], b[1]).total)
                               for a, b in zip(marks, marks[1:])]
        return got

    def _send(self, data, got, t0, wrote, gaps):
        """Write `data`, taking what comes back meanwhile (transport.write_reading): a board
        that answers each request as it reads must not block on us while we block on it.
        Keeps the gap since the previous write (`wrote`) in `gaps`; -> when this write began."""
        now = time.monotonic()
        if wrote is not None:
            gaps.append(now - wrote)
        if len(data) > WRITE_ALONE:
            write_reading(self.stream, data, lambda chunk: self._take(got, t0, chunk))
        else:
            self._write(data)
        self.bytes_out += len(data)
        return now

    def stall_in_gap(self, gap: float) -> float:
        """The stall inside the gap between two pieces of the last answer that is `gap` s long
        (the one a judgement of its pieces measured)."""
        near = min(self.gap_stalls, key=lambda g: abs(g[0] - gap), default=None)
        return near[1] if near else self.stall.total

    def _read_for(self, got, t0, deadline, frames_done, linger=0.0, last_look=None):
        """last_look: (watch, mark after the last write, window) for the final listening: a
        silence goes on by what the host stalled the target meanwhile, and at the deadline what
        is already there is taken (what came while this host kept us from reading is late, not
        missing)."""
        n_start = len(got)
        self._watch = last_look[0] if last_look else None
        self._piece_marks = []   # (s after t0, transport.stall mark) of each piece, when watched
        while True:
            now = time.monotonic()
            if getattr(self, "closed", False):  # (nothing more can come)
                return
            if now >= deadline:
                if not last_look:
                    return
                if frames_done is not None or len(got) == n_start:   # no (whole) answer yet:
                    # was the target let run meanwhile?
                    later = silence_deadline(*last_look, self.local)
                    if later > deadline + 0.001:
                        deadline = later
                        continue
                last_look = None
                wait = 0.0
            else:
                wait = deadline - now
            # (asked only once what has come is read: it parses all of it each time)
            if frames_done is not None and got and not self.stream.pending() \
                    and frames_done(b"".join(d for _, d in got)):
                if linger <= 0:
                    return
                frames_done, deadline = None, min(deadline, now + linger)
                continue
            data = self._read(wait)
            if not data and not wait:
                return
            self._take(got, t0, data)
            if data and getattr(self, "_silence", None):
                deadline = max(deadline, time.monotonic() + self._silence)

    def _take(self, got, t0, data):
        if not data:
            return
        got.append((time.monotonic() - t0, data))
        if self._watch is not None:
            self._piece_marks.append((got[-1][0], self._watch.mark()))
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
        self.local = on_this_host(url)
        if self.local and reference is None:
            monitor().watch_peer(url)   # our board's process (fuzz's reference serves it), if any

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
            self.stream, self.local = reattach(self.stream, address)
        except TransportError as exc:
            raise TargetError(str(exc)) from None
        self.url = address.url


class TcpTarget(_RealTarget):
    request_mark = END_MARKER

    def __init__(self, host, port, reference=None):
        self.addr = (host, port)
        self.reference = reference
        self.bytes_out = self.bytes_in = 0
        self.local = on_this_host(host)
        if self.local and reference is None:   # (a module of ours in this process: none)
            monitor().watch_peer(host, port)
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
        self.addr = (address.host, address.port)
        try:
            self.stream, self.local = reattach(self.stream, address)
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
        watch = monitor()
        m_start = watch.mark()
        t0 = m_start.t
        self.write_times, self.write_gaps, self.gap_stalls = [0.0], [], []
        self.first_answer = None   # s after the connect
        m_first = None
        try:
            s = socket.create_connection(self.addr, timeout=timeout)
        except OSError as exc:
            self.stall, self.waited = watch.between(m_start, watch.mark()), 0.0
            return b"", f"a new connection is refused ({exc.strerror or exc})"
        got = b""
        deadline = t0 + timeout
        try:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.sendall(probe)
            self.bytes_out += len(probe)
            last_look = False
            while not split_messages(got, "response"):
                left = deadline - time.monotonic()
                if left <= 0:
                    later = silence_deadline(watch, m_start, timeout, self.local)
                    if later > deadline + 0.001:   # the host stalled the module meanwhile
                        deadline = later
                        continue
                    if last_look:   # one look at what came while this host kept us from reading
                        break
                    last_look, left = True, 0.0005
                s.settimeout(left)
                try:
                    data = s.recv(4096)
                except socket.timeout:
                    continue
                if not data:
                    break
                if not got:
                    self.first_answer, m_first = time.monotonic() - t0, watch.mark()
                got += data
        except OSError:
            pass
        finally:
            s.close()
            m_end = watch.mark()
            self.waited = m_end.t - t0
            self.stall = watch.between(m_start, m_end)
            self.stall_to_first = watch.between(m_start, m_first) if m_first else Stall()
        self.bytes_in += len(got)
        return got, None
