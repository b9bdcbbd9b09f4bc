"""The recorder: sits between host software and a board (a pty for the host, the board on any
pyserial URL) or between a TCP client and the module, forwards every byte both ways unchanged
and in order, and records both directions.

Forwarding comes first and recording second, so the recorder adds only a thread hop; the writer
flushes every WINDOW_S, so a killed recorder loses at most about the last half second.
"""
from __future__ import annotations

import asyncio
import errno
import os
import select
import threading
import time
import tty

import serial

from tetra_conformance.transport import SerialStream, TransportError, UnaskedWatch, write_all

from tetra_conformance.spec import FramingError
from tetra_conformance.spec.grammar import GrammarError
from tetra_conformance.spec.stream import capture_decoder

from .writer import CaptureWriter


class RecorderError(Exception):
    pass


class DecodedChannel:
    """For the optional decoded channel: frames cut and decoded per direction, as they pass."""

    def __init__(self, writer, link, board, grammar):
        self.writer, self.link, self.board, self.g = writer, link, board, grammar
        self.dec = {"host_to_board": capture_decoder("request"),
                    "board_to_host": capture_decoder("reply")}
        self.last_code = None

    def __call__(self, direction, data, t):
        for ev in self.dec[direction].feed(data):
            if isinstance(ev, FramingError):
                msg = {"direction": direction, "kind": "framing-error", "command": None,
                       "hex": ev.raw.hex(" "), "fields": {}, "errors": [ev.reason]}
            else:
                try:
                    d = self.g.decode(ev.raw, self.board,
                                      None if direction == "host_to_board" else self.last_code)
                except GrammarError as exc:
                    msg = {"direction": direction, "kind": "invalid", "command": None,
                           "hex": ev.raw.hex(" "), "fields": {}, "errors": [str(exc)]}
                else:
                    if direction == "host_to_board":
                        self.last_code = d.command
                        self._expect(d.command)
                    msg = {"direction": direction, "kind": d.kind, "command": d.command,
                           "hex": ev.raw.hex(" "), "fields": {k: v for k, v in d.fields.items()},
                           "errors": list(d.errors)}
            self.writer.add_decoded(self.link, msg, t)


    def _expect(self, code):
        # answers of fixed length may hold 0x03 (AA, BV): tell the reply decoder, as replay does
        cmd = self.g.commands[self.board].get(code) if code else None
        self.dec["board_to_host"].expect(cmd.ok_reply_len if cmd is not None else None)


class SerialRecorder:
    def __init__(self, device_url: str, writer: CaptureWriter, link: str, decoded=None, log=None):
        try:
            self.stream = SerialStream(device_url, timeout=0.05)
        except TransportError as exc:
            raise RecorderError(str(exc)) from None
        # a board that sends on and on unasked is recorded as it is, and said once
        self.unasked = UnaskedWatch(log or (lambda msg: None))
        self.writer = writer
        self.link = link
        self.decoded = decoded  # a DecodedChannel, or None: the decoded channel is optional
        self.stop = threading.Event()
        self.counts = {"host_to_board": 0, "board_to_host": 0}
        master, slave = os.openpty()
        tty.setraw(slave)
        # Keep the slave open ourselves: a host closing and reopening it then never makes the
        # master fail with EIO, and bytes written while no host has it open wait in the pty.
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        self._threads = [threading.Thread(target=self._host_to_board, daemon=True, name="rec-h2b"),
                         threading.Thread(target=self._board_to_host, daemon=True, name="rec-b2h")]
        self.error: str | None = None
        self._order = threading.Lock()  # the two directions are recorded in the order they happened

    def start(self):
        for t in self._threads:
            t.start()
        return self

    def _host_to_board(self):
        fd = self._master
        try:
            while not self.stop.is_set():
                r, _, _ = select.select([fd], [], [], 0.1)
                if not r:
                    continue
                try:
                    data = os.read(fd, 4096)
                except OSError as exc:
                    if exc.errno == errno.EIO:
                        time.sleep(0.005)
                        continue
                    raise
                # Each direction forwards and records under one lock: whatever a forwarded piece
                # provokes (the board's answer, the host's next request) is forwarded, timed
                # and recorded after it, so both channels keep the order things happened in.
                with self._order:
                    t = time.time_ns()
                    self.stream.write(data, flush=False)
                    self.unasked.asked()
                    self._record("host_to_board", data, t)
        except (OSError, serial.SerialException) as exc:
            self.error = f"host side: {exc}"
            self.stop.set()

    def _board_to_host(self):
        try:
            while not self.stop.is_set():
                data = self.stream.read(0.05)
                if not data:
                    continue
                self.unasked.sent(len(data))  # (before forwarding: a host not reading blocks it)
                with self._order:
                    t = time.time_ns()
                    write_all(self._master, data)
                    self._record("board_to_host", data, t)
        except (OSError, serial.SerialException) as exc:
            self.error = f"board side: {exc}"
            self.stop.set()

    def _record(self, direction, data, t):
        self.writer.add(self.link, direction, data, t)
        self.counts[direction] += len(data)
        if self.decoded:
            self.decoded(direction, data, t)

    def run(self, tick_s=0.05):
        """Until stop is set (a signal handler sets it): tick the writer so it flushes."""
        while not self.stop.wait(tick_s):
            self.writer.tick()

    def close(self):
        self.stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(1.0)
        self.writer.close()
        self.stream.close()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


class TcpRecorder:
    """A TCP proxy: every client connection gets its own upstream connection and its own link
    `tcp/<n>` in the capture."""

    def __init__(self, upstream: tuple[str, int], listen: tuple[str, int], writer: CaptureWriter):
        self.upstream = upstream
        self.listen = listen
        self.writer = writer
        self.connections = 0
        self.counts = {"client_to_module": 0, "module_to_client": 0}
        self.address = None
        self._stop: asyncio.Event | None = None

    async def _pump(self, reader, writer, link, direction):
        try:
            while True:
                data = await reader.read(65536)
                if not data:
                    break
                t = time.time_ns()
                writer.write(data)
                self.writer.add(link, direction, data, t)
                self.counts[direction] += len(data)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            try:
                writer.close()
            except Exception:  # noqa: BLE001  (already gone)
                pass

    async def _client(self, creader, cwriter):
        n = self.connections
        self.connections += 1
        link = f"tcp/{n}"
        try:
            ureader, uwriter = await asyncio.open_connection(*self.upstream)
        except OSError as exc:
            self.log(f"connection {n}: upstream {self.upstream[0]}:{self.upstream[1]}: {exc}")
            cwriter.close()
            return
        await asyncio.gather(self._pump(creader, uwriter, link, "client_to_module"),
                             self._pump(ureader, cwriter, link, "module_to_client"))

    def log(self, msg):
        print(msg, flush=True)

    async def serve(self, on_ready=None, stop: asyncio.Event | None = None):
        self._stop = stop or asyncio.Event()
        server = await asyncio.start_server(self._client, *self.listen)
        self.address = server.sockets[0].getsockname()[:2]
        if on_ready:
            on_ready(self.address)

        async def ticker():
            while not self._stop.is_set():
                self.writer.tick()
                await asyncio.sleep(0.05)
        tick = asyncio.ensure_future(ticker())
        try:
            await self._stop.wait()
        finally:
            server.close()
            tick.cancel()
            self.writer.close()
