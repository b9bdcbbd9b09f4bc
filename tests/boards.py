"""Helpers for driving reference boards in tests: in-process (sans-I/O) and over a real pty."""
from __future__ import annotations

import serial

from tetra_conformance.conformance.reference_impl.clock import ManualClock
from tetra_conformance.conformance.reference_impl.serial_server import make_board, start_pty_board
from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar

G = serial_grammar()


class Sim:
    """A board model driven in-process with an injected clock."""

    def __init__(self, board, **kw):
        self.clock = ManualClock()
        self.model = make_board(board, now=self.clock(), **kw)
        self.board = board

    def raw(self, data: bytes, wait: float = 0.0) -> bytes:
        self.model.receive(data, self.clock())
        out = self.model.poll(self.clock())
        if wait:
            end = self.clock() + wait
            while True:
                dl = self.model.next_deadline()
                if dl is None or dl > end:
                    break
                self.clock.advance(max(0.0, dl - self.clock()))
                out += self.model.poll(self.clock())
            self.clock.advance(max(0.0, end - self.clock()))
            out += self.model.poll(self.clock())
        return out

    def send(self, code, *values, wait=0.0):
        raw = self.raw(G.encode_request(code, list(values), self.board), wait)
        return G.decode(raw, self.board, code) if raw else None

    def tick(self, seconds):
        self.clock.advance(seconds)
        self.model.advance(self.clock())


class PtyClient:
    """A host program's view: pyserial on the board's pty, frames cut by the stream decoder."""

    def __init__(self, board, clock=None, **kw):
        self.clock = clock or ManualClock()
        self.server = start_pty_board(board, clock=self.clock, **kw)
        self.port = serial.Serial(self.server.path, 115200, timeout=2)
        self.board = board
        self.dec = StreamDecoder("reply")

    def exchange_raw(self, data: bytes, code=None) -> bytes:
        self.port.write(data)
        frames = []
        while not frames:
            chunk = self.port.read(1)
            if not chunk:
                return b""
            chunk += self.port.read(self.port.in_waiting)
            frames = [e for e in self.dec.feed(chunk) if not isinstance(e, FramingError)]
        return frames[0].raw

    def send(self, code, *values):
        raw = self.exchange_raw(G.encode_request(code, list(values), self.board))
        return G.decode(raw, self.board, code) if raw else None

    def close(self):
        self.port.close()
        self.server.shutdown()
        self.server.thread.join(2)
