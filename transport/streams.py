"""Byte streams to a device: a serial port (any pyserial URL or device) or a TCP socket, with
one surface: write, read (waiting up to a timeout for the first byte, then taking what is
there), pending, drain, reopen, close.

Every drain is bounded by bytes and by time: a target that never stops sending (a babbling
board) makes `drain` raise `Babbling`, "the target sends without being asked (N bytes in T s)",
instead of hanging whoever waits for it to be quiet.
"""
from __future__ import annotations

import os
import select
import socket
import time

import serial

from tetra_conformance.spec.framing import BAUD

from .address import Address, parse_target

DRAIN_MAX_BYTES = 4096   # more than any late answer (IC/IV's 1005 bytes) a board can owe us
DRAIN_MAX_S = 0.5        # a quiet line is quiet well within this
DRAIN_SETTLE_S = 0.01    # after a leftover byte, this much silence ends a drain


class TransportError(OSError):
    pass


class Babbling(TransportError):
    """The target sent more than a drain allows without being asked."""

    def __init__(self, n_bytes: int, seconds: float, sample: bytes = b""):
        self.n_bytes, self.seconds, self.sample = n_bytes, seconds, sample
        super().__init__(f"the target sends without being asked ({n_bytes} bytes in {seconds:.2f} s)")


def write_all(fd: int, data: bytes) -> None:
    """os.write until all of `data` is out (a pty takes what fits)."""
    while data:
        try:
            n = os.write(fd, data)
        except BlockingIOError:
            select.select([], [fd], [], 0.1)
            continue
        data = data[n:]


class Stream:
    """Subclasses: _write(bytes), read(timeout) -> bytes, pending() -> bool, reopen(), close()."""
    closed = False
    # More than this in answer to one write is not an answer (a babbling target): whoever reads
    # an exchange calls `count_answer`. Serial: the longest answers (IC/IV, 1005 bytes) twice
    # over, and less than a line-rate babbler sends in one response window (300 ms, 3.4 KB).
    max_answer = 2560

    def count_answer(self, n_bytes: int, seconds: float, sample: bytes = b"") -> None:
        if n_bytes > self.max_answer:
            raise Babbling(n_bytes, seconds, sample[:32])

    def write(self, data: bytes, flush: bool = True) -> None:
        """flush=False: hand the bytes to the OS and return (a recorder forwarding them)."""
        self._write(data) if flush else self._write_nowait(data)

    def _write_nowait(self, data):
        self._write(data)

    def write_concurrently(self, data: bytes) -> None:
        """Write from a thread of its own while another thread reads (write_reading)."""
        self._write(data)

    def cancel_write(self) -> None:
        """End a write_concurrently that cannot go on (the caller is leaving: Ctrl-C)."""

    def forget_cancel(self) -> None:
        """Drop a cancel no write took, so that it cannot cut the next write short."""

    def drain(self, quiet: float = 0.0, max_bytes: int = DRAIN_MAX_BYTES,
              max_s: float = DRAIN_MAX_S) -> bytes:
        """Take what is waiting (and, with `quiet`, what more comes until that much silence).
        Once something came, it waits for at least DRAIN_SETTLE_S of silence: a late answer is
        taken whole, and a target that goes on sending is seen to. Raises Babbling when more
        than `max_bytes` arrive or it is not quiet within `max_s`."""
        from .stall import AGAIN, STALL_MIN, monitor
        out = bytearray()
        t0 = time.monotonic()
        watch, again = monitor(), AGAIN
        while True:
            wait = max(quiet, DRAIN_SETTLE_S if out else 0.0)
            if wait <= 0 and not self.pending():
                return bytes(out)
            m0 = watch.mark() if wait > 0 else None
            chunk = self.read(wait)
            if not chunk:
                # a quiet the host stalled (the tty layer holding what was sent, our reader
                # kept from running) is no quiet: listened for again, at most AGAIN times
                if m0 is not None and again and not self.closed \
                        and watch.between(m0, watch.mark()).total >= STALL_MIN:
                    again -= 1
                    continue
                return bytes(out)  # quiet (a closed peer reads as pending but empty)
            out += chunk
            took = time.monotonic() - t0
            if len(out) > max_bytes or took > max_s:
                raise Babbling(len(out), took, bytes(out[:32]))


WRITE_ALONE = 256   # bytes: a write this short cannot fill a link's buffers both ways


def write_reading(stream: Stream, data: bytes, take) -> None:
    """Write `data` while handing whatever comes back meanwhile to take(bytes). A board that
    answers each request as it reads it blocks writing to us once our input buffer is full; if
    we were blocked writing to it all the while, neither would move again (a long input of
    valid requests did that). The write goes on in a thread of its own, the reading here."""
    if len(data) <= WRITE_ALONE:
        stream.write(data)
        return
    import threading
    failed = []

    def write():
        try:
            stream.write_concurrently(data)
        except Exception as exc:  # (raised again in the caller's thread below)
            failed.append(exc)
    writer = threading.Thread(target=write, name="write-reading", daemon=True)
    writer.start()
    try:
        while writer.is_alive():
            chunk = stream.read(0.01)
            if chunk:
                take(chunk)
    except KeyboardInterrupt:  # (and SIGTERM): the command is leaving
        _stop_writing(stream, writer)
        raise
    except BaseException:
        writer.join()
        raise
    writer.join()
    if failed:
        raise failed[0]


def _stop_writing(stream: Stream, writer) -> None:
    """The board, no longer read, reads no more either: a write blocked on it would be waited
    for for ever. Cancelled only while it is still blocked: a cancel that finds no write to end
    is kept by pyserial and would cut short the next one (a restore after Ctrl-C)."""
    writer.join(0.1)
    if writer.is_alive():
        stream.cancel_write()
        writer.join(1.0)
        stream.forget_cancel()


class SerialStream(Stream):
    def __init__(self, url: str, timeout: float = 0.01):
        try:
            self.port = serial.serial_for_url(url, baudrate=BAUD, timeout=timeout)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f"cannot open {url}: {exc}") from None
        self.url = url
        self._timeout = self.port.timeout
        from .stall import monitor, through_a_tty
        if through_a_tty(url):
            # its bytes go through this host's tty layer (transport/stall.py); every serial
            # link, target and recorder opens one of these, so this is where it is watched
            monitor().watch_tty()

    def _write(self, data):
        self.port.write(data)
        self.port.flush()

    def _write_nowait(self, data):
        self.port.write(data)

    def cancel_write(self):
        cancel = getattr(self.port, "cancel_write", None)  # (posix ports; not every URL handler)
        if cancel is not None:
            cancel()

    def forget_cancel(self):
        # pyserial keeps a cancel in a pipe until a write reads it
        pipe = getattr(self.port, "pipe_abort_write_r", None)
        if pipe is not None:
            try:
                os.read(pipe, 1000)
            except (BlockingIOError, OSError):
                pass

    def read(self, timeout: float) -> bytes:
        """What the port has, waiting up to `timeout` for the first byte. Setting pyserial's
        timeout reconfigures the port (a tcsetattr), so only when it changes."""
        t = round(max(0.0005, min(timeout, 0.05)), 4)
        if t != self._timeout:
            self.port.timeout = self._timeout = t
        data = self.port.read(1)
        if data and self.port.in_waiting:
            data += self.port.read(self.port.in_waiting)
        return data

    def pending(self) -> bool:
        return bool(self.port.in_waiting)

    def reopen(self):
        # a new port object, not close() and open(): pyserial's ports are io.RawIOBase, which
        # stays closed for flush() after a close (loop:// then fails "I/O operation on closed file")
        try:
            self.port.close()
            time.sleep(0.05)  # closed long enough to be seen: a board (our pty's too) resets on it
            self.port = serial.serial_for_url(self.url, baudrate=BAUD, timeout=self._timeout)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise TransportError(f"cannot reopen {self.url}: {exc}") from None

    def close(self):
        self.port.close()


class TcpStream(Stream):
    max_answer = 1 << 16   # a module's answers are text lines; a batch of them stays well below

    def __init__(self, host: str, port: int, connect_timeout: float = 3.0):
        self.addr = (host, port)
        self.connect_timeout = connect_timeout
        self._connect()

    def _connect(self):
        try:
            self.sock = socket.create_connection(self.addr, timeout=self.connect_timeout)
            # small writes back to back (a request, then a probe): Nagle would hold the second
            # until the first is acknowledged, 40 ms later
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            raise TransportError(f"cannot connect to {self.addr[0]}:{self.addr[1]}: "
                                 f"{exc.strerror or exc}") from None
        self.closed = False
        # set by cancel_write, cleared only by a new connection: a writer that starts after the
        # cancel (scheduled late) must not clear it, or no new connection would be made
        self._cancelled = False

    def _write(self, data):
        if self.closed:
            return
        try:
            self.sock.sendall(data)
        except OSError:
            self.closed = True

    def write_concurrently(self, data: bytes) -> None:
        # A duplicate of the socket, with a timeout of its own: the reading thread sets the
        # timeout of `self.sock` at every read, which would cut a long send short.
        if self.closed:
            return
        try:
            with self.sock.dup() as sock:
                sock.settimeout(30.0)
                sock.sendall(data)
        except OSError:
            self.closed = True

    def cancel_write(self):
        """Shut the connection (its duplicate's with it): a send blocked on a module that no
        longer reads ends at once instead of after its 30 s."""
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._cancelled = True

    def forget_cancel(self):
        """A connection a cancel shut is made again, so that what follows (a restore) reaches
        the module; if it cannot be, the stream stays closed."""
        if self._cancelled:
            try:
                self.reopen()
            except TransportError:
                self.closed = True

    def read(self, timeout: float) -> bytes:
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
            self.closed = True  # the peer closed; nothing more will come
        return data

    def pending(self) -> bool:
        if self.closed:
            return False
        # (a peek, not select(): select fails on descriptors past 1024)
        old = self.sock.gettimeout()
        self.sock.settimeout(0)   # (with a timeout set, Python waits for data even in a peek)
        try:
            self.sock.recv(1, socket.MSG_PEEK)
            return True   # data, or b"" from a closed peer
        except OSError:   # BlockingIOError: nothing waiting
            return False
        finally:
            self.sock.settimeout(old)

    def reopen(self):
        try:
            self.sock.close()
        except OSError:
            pass
        self._connect()

    def close(self):
        self.sock.close()


def open_serial(url: str, timeout: float = 0.01) -> SerialStream:
    return SerialStream(url, timeout)


def open_stream(address: Address | str, board: str = "drive") -> Stream:
    """A stream to a serial or TCP address (a reference target is started by its caller,
    which then opens the pty or port it serves on)."""
    if isinstance(address, str):
        address = parse_target(address, board)
    if address.kind == "tcp":
        return TcpStream(address.host, address.port)
    if address.kind == "serial":
        return SerialStream(address.url)
    raise TransportError(f"{address.text}: start the {address.kind} target first, then open "
                         f"the port it serves on")


def reattach(old: Stream, address: Address) -> tuple[Stream, bool]:
    """The target was started again at `address` (a new pty, a new port): `old` closed (it may
    already be dead), a stream to the new one opened, and the process serving it watched for
    its stalls when it is on this host. -> (the stream, on this host?); TransportError if the
    new one cannot be opened."""
    from .stall import monitor, on_this_host
    try:
        old.close()
    except OSError:   # (serial.SerialException is one)
        pass
    stream = open_stream(address)
    tcp = address.kind == "tcp"
    local = on_this_host(address.host if tcp else address.url)
    if local:
        monitor().watch_peer(*((address.host, address.port) if tcp else (address.url,)))
    return stream, local


class UnaskedWatch:
    """For a recorder: says once when a board sends on and on while the host sends nothing
    ("the target sends without being asked (N bytes in T s)"); forwarding goes on."""

    def __init__(self, report, max_bytes: int = DRAIN_MAX_BYTES, max_s: float = 1.0,
                 clock=time.monotonic):
        self.report, self.max_bytes, self.max_s, self.clock = report, max_bytes, max_s, clock
        self.unasked = 0
        self.since = None
        self.told = False

    def asked(self):
        self.unasked, self.since = 0, None

    def sent(self, n: int):
        now = self.clock()
        if self.since is None:
            self.since = now
        self.unasked += n
        took = now - self.since
        if not self.told and (self.unasked > self.max_bytes or (took > self.max_s and self.unasked > 64)):
            self.told = True
            self.report(str(Babbling(self.unasked, took)))
