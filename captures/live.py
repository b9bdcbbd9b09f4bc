"""The live view: what the recorder writes, also served over the Foxglove WebSocket protocol as
it happens (foxglove-sdk), on the same channels with the same schemas as the MCAP file:
`/tetra/<link>/<direction>` (tetra.pieces.v1, one read per message), `/tetra/<link>/decoded`
(tetra.Frame) and `/tetra/<link>/violations` (tetra.Violation, replay's rules judged live).

`LiveWriter` stands in for the CaptureWriter: everything goes to the file and to the server.
`LiveJudge` feeds replay's sans-I/O SerialReplay and writes each new violation.
"""
from __future__ import annotations

import json
import threading

from . import layout
from .writer import DECODED_SCHEMA, VIOLATION_SCHEMA


class LiveError(Exception):
    pass


class LiveServer:
    def __init__(self, host: str, port: int, name="tetra-conform record"):
        try:
            import foxglove
        except ImportError:
            raise LiveError("--live needs the foxglove-sdk package: pip install "
                            "'tetra-conformance[live]'") from None
        self._fg = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except Exception as exc:  # the SDK raises its own error types for a busy port
            raise LiveError(f"--live {host}:{port}: {exc}") from None
        self.host, self.port = host, self.server.port
        self.channels: dict[str, object] = {}
        self._lock = threading.Lock()

    def channel(self, link, kind, direction=None):
        t = layout.topic(link, kind)
        ch = self.channels.get(t)
        if ch is None:
            with self._lock:
                ch = self.channels.get(t)
                if ch is None:
                    fg = self._fg
                    if kind in ("decoded", "violations"):
                        name, schema = (("tetra.Frame", DECODED_SCHEMA) if kind == "decoded"
                                        else ("tetra.Violation", VIOLATION_SCHEMA))
                        ch = fg.Channel(t, message_encoding="json", context=self.context,
                                        schema=fg.Schema(name=name, encoding="jsonschema",
                                                         data=json.dumps(schema).encode()),
                                        metadata={"link": link})
                    else:
                        # no schema, as in the file (the layout is tetra.pieces.v1)
                        ch = fg.Channel(t, message_encoding=layout.ENCODING, context=self.context,
                                        schema=fg.Schema(name="", encoding="", data=b""),
                                        metadata={"link": link, "direction": kind})
                    self.channels[t] = ch
        return ch

    def advertise(self, link, directions):
        """Channels known before any traffic, so a viewer that connects first sees them all."""
        for d in (*directions, "decoded", "violations"):
            self.channel(link, d)

    def stop(self):
        self.server.stop()


class LiveWriter:
    """A CaptureWriter that also serves what it writes."""

    def __init__(self, writer, live: LiveServer):
        self.writer = writer
        self.live = live

    def add(self, link, direction, data, t_ns=None):
        self.writer.add(link, direction, data, t_ns)
        if data and t_ns is not None:
            self.live.channel(link, direction).log(layout.pack_pieces(t_ns, [(t_ns, bytes(data))]),
                                                   log_time=t_ns)

    def add_decoded(self, link, frame_json, t_ns):
        self.writer.add_decoded(link, frame_json, t_ns)
        self.live.channel(link, "decoded").log(frame_json, log_time=t_ns)

    def add_violation(self, link, violation_json, t_ns):
        self.writer.add_violation(link, violation_json, t_ns)
        self.live.channel(link, "violations").log(violation_json, log_time=t_ns)

    def close(self):
        self.writer.close()
        self.live.stop()

    def __getattr__(self, name):
        return getattr(self.writer, name)


class LiveJudge:
    """Replay's rules as the traffic passes: the same sans-I/O SerialReplay that judges a file."""

    def __init__(self, writer, link, board, grammar, timeout_s):
        from .replay import SerialReplay
        self.writer, self.link = writer, link
        self._t0 = [None]
        self.replay = SerialReplay(link, board, grammar, timeout_s, self._t0)
        self._sent = 0
        self._lock = threading.Lock()

    def __call__(self, direction, data, t_ns):
        with self._lock:
            t = t_ns / 1e9
            if self._t0[0] is None:
                self._t0[0] = t
            self.replay.feed(t, direction, data)
            new = self.replay.ctx.violations[self._sent:]
            self._sent = len(self.replay.ctx.violations)
        for v in new:
            self.writer.add_violation(self.link, {k: val for k, val in v.to_json().items()
                                                  if k != "around"}, t_ns)


class TcpLiveJudge:
    """For `record tcp`: every message decoded (the decoded channel) and replay's TcpReplay
    judging each connection as it passes (the violations channel). The proxy runs in one asyncio
    thread, so pieces come in order."""

    def __init__(self, writer, grammar, profile):
        self.writer, self.g, self.profile = writer, grammar, profile
        self.links: dict = {}

    def _link(self, link):
        state = self.links.get(link)
        if state is None:
            from tetra_conformance.spec.tcp_stream import TcpFramer
            from .replay import TcpReplay
            t0 = [None]
            state = self.links[link] = {
                "t0": t0, "sent": 0,
                "framers": {"client_to_module": TcpFramer("request"), "module_to_client": TcpFramer("response")},
                "replay": TcpReplay(link, self.g, self.profile.timing("tcp").response_timeout, t0, self.profile)}
        return state

    def __call__(self, link, direction, data, t_ns):
        from tetra_conformance.spec.tcp_stream import TcpMessage
        st = self._link(link)
        t = t_ns / 1e9
        if st["t0"][0] is None:
            st["t0"][0] = t
        for m in st["framers"][direction].feed(data):
            if not isinstance(m, TcpMessage):
                continue
            d = self.g.decode(m.raw)
            self.writer.add_decoded(link, {"direction": direction, "kind": d.kind, "command": d.command,
                                           "hex": m.raw.hex(" "), "fields": dict(getattr(d, "fields", {}) or {}),
                                           "errors": [str(e) for e in d.errors]}, t_ns)
        r = st["replay"]
        r.feed(t, direction, data)
        new, st["sent"] = r.ctx.violations[st["sent"]:], len(r.ctx.violations)
        for v in new:
            self.writer.add_violation(link, {k: val for k, val in v.to_json().items() if k != "around"}, t_ns)


class JudgingWriter:
    """A writer that also hands every piece to a judge (TcpLiveJudge) after recording it."""

    def __init__(self, writer, judge):
        self.writer, self.judge = writer, judge

    def add(self, link, direction, data, t_ns=None):
        self.writer.add(link, direction, data, t_ns)
        if data and t_ns is not None:
            self.judge(link, direction, data, t_ns)

    def __getattr__(self, name):
        return getattr(self.writer, name)


class Ordered:
    """The recorder's two forwarding threads call back as bytes pass; the host's request can
    reach us after the board's answer to it (the answer races the callback). Decoding and judging
    need time order: hold each piece HOLD_S, then hand them on in time order from one thread."""

    HOLD_S = 0.05

    def __init__(self, *callbacks):
        import heapq
        self._heapq = heapq
        self.callbacks = [c for c in callbacks if c is not None]
        self._heap: list = []
        self._seq = 0
        self._cv = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, daemon=True, name="rec-decode")
        self._thread.start()

    def __call__(self, direction, data, t_ns):
        with self._cv:
            self._seq += 1
            self._heapq.heappush(self._heap, (t_ns, self._seq, direction, bytes(data)))
            self._cv.notify()

    def _due(self, everything):
        import time
        limit = time.time_ns() - int(self.HOLD_S * 1e9)
        out = []
        while self._heap and (everything or self._heap[0][0] <= limit):
            out.append(self._heapq.heappop(self._heap))
        return out

    def _run(self):
        while True:
            with self._cv:
                self._cv.wait(self.HOLD_S / 2)
                stopped = self._stopped
                due = self._due(stopped)
            for t, _, direction, data in due:
                for c in self.callbacks:
                    c(direction, data, t)
            if stopped:
                return

    def close(self):
        """Hand on everything held (call before the writer closes)."""
        with self._cv:
            self._stopped = True
            self._cv.notify()
        self._thread.join(5)


def fan_out(*callbacks):
    callbacks = [c for c in callbacks if c is not None]
    return Ordered(*callbacks) if callbacks else None
