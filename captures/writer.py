"""Write a capture: bytes per link and direction, grouped into tetra.pieces.v1 messages.

Thread-safe (the recorder's forwarding threads share one writer). Every WINDOW_S the groups are
written and the MCAP chunk is finished and flushed to disk, so a killed recorder loses at most
about the last half second; `close()` writes the summary and footer (a valid file).
"""
from __future__ import annotations

import json
import threading
import time

from mcap.writer import CompressionType, Writer

from tetra_conformance.spec.tool_version import tool_version

from . import layout

try:
    import zstandard  # noqa: F401  (mcap compresses chunks with it when present)
    _COMPRESSION = CompressionType.ZSTD
except ImportError:  # pragma: no cover
    _COMPRESSION = CompressionType.NONE




class CaptureWriter:
    def __init__(self, path, *, board: str, profile: str = "default", revision: str = "manual",
                 source: str = "recorder", clock_ns=time.time_ns, chunk_size: int = 4 * 1024 * 1024):
        self.path = str(path)
        self._file = open(self.path, "wb")
        self._mcap = Writer(self._file, compression=_COMPRESSION, chunk_size=chunk_size)
        self._mcap.start(profile="tetra", library=f"tetra-conformance {tool_version()}")
        self._mcap.add_metadata(layout.METADATA_NAME, {
            "board": board, "profile": profile, "revision": revision, "source": source,
            "layout": layout.ENCODING})
        self._channels: dict[str, int] = {}
        self._groups: dict[int, list] = {}    # channel id -> [(t_ns, bytes)]
        self._group_bytes: dict[int, int] = {}
        self._seq = 0
        self._lock = threading.Lock()
        self._clock_ns = clock_ns
        self._last_flush = clock_ns()
        self._closed = False
        self._decoded_schema = None
        self.bytes = 0

    def channel(self, link: str, direction: str) -> int:
        t = layout.topic(link, direction)
        cid = self._channels.get(t)
        if cid is None:
            cid = self._mcap.register_channel(t, layout.ENCODING, 0,
                                              {"link": link, "direction": direction})
            self._channels[t] = cid
        return cid

    def add(self, link: str, direction: str, data: bytes, t_ns: int | None = None):
        """Record one read of `data` that arrived at t_ns (default: now)."""
        if not data:
            return
        with self._lock:
            if self._closed:
                return
            t_ns = self._clock_ns() if t_ns is None else t_ns
            cid = self.channel(link, direction)
            group = self._groups.setdefault(cid, [])
            if group and t_ns < group[-1][0]:
                t_ns = group[-1][0]  # a wall clock stepped back: pieces stay in order
            if group and (t_ns - group[0][0] > layout.WINDOW_S * 1e9
                          or len(group) >= layout.MAX_PIECES
                          or self._group_bytes[cid] + len(data) > layout.MAX_MESSAGE_BYTES):
                self._write_group(cid)
                group = self._groups.setdefault(cid, [])
            group.append((t_ns, bytes(data)))
            self._group_bytes[cid] = self._group_bytes.get(cid, 0) + len(data)
            self.bytes += len(data)

    def add_decoded(self, link: str, frame_json: dict, t_ns: int):
        """Optional Foxglove-friendly channel: one JSON message per decoded frame."""
        with self._lock:
            if self._decoded_schema is None:
                self._decoded_schema = self._mcap.register_schema(
                    "tetra.Frame", "jsonschema", json.dumps(DECODED_SCHEMA).encode())
            t = layout.topic(link, "decoded")
            cid = self._channels.get(t)
            if cid is None:
                cid = self._mcap.register_channel(t, "json", self._decoded_schema, {"link": link})
                self._channels[t] = cid
            self._seq += 1
            self._mcap.add_message(cid, log_time=t_ns, publish_time=t_ns, sequence=self._seq,
                                   data=json.dumps(frame_json).encode())

    def add_violation(self, link: str, violation_json: dict, t_ns: int):
        """Optional channel beside the decoded one: one JSON message per violation (replay's
        rules, judged as the traffic passes)."""
        with self._lock:
            if self._closed:
                return
            if getattr(self, "_violation_schema", None) is None:
                self._violation_schema = self._mcap.register_schema(
                    "tetra.Violation", "jsonschema", json.dumps(VIOLATION_SCHEMA).encode())
            t = layout.topic(link, "violations")
            cid = self._channels.get(t)
            if cid is None:
                cid = self._mcap.register_channel(t, "json", self._violation_schema, {"link": link})
                self._channels[t] = cid
            self._seq += 1
            self._mcap.add_message(cid, log_time=t_ns, publish_time=t_ns, sequence=self._seq,
                                   data=json.dumps(violation_json).encode())

    def _write_group(self, cid):
        group = self._groups.pop(cid, None)
        self._group_bytes[cid] = 0
        if not group:
            return
        t0 = group[0][0]
        self._seq += 1
        self._mcap.add_message(cid, log_time=t0, publish_time=t0, sequence=self._seq,
                               data=layout.pack_pieces(t0, group))

    def tick(self, force: bool = False):
        """Write what is grouped and flush to disk, at most every WINDOW_S (unless forced)."""
        with self._lock:
            if self._closed:
                return
            now = self._clock_ns()
            if not force and now - self._last_flush < layout.WINDOW_S * 1e9:
                return
            self._flush_locked(now)

    def _flush_locked(self, now):
        # Oldest group first, so a file-order reader sees the channels interleaved in time.
        for cid in sorted(self._groups, key=lambda c: self._groups[c][0][0] if self._groups[c] else 0):
            self._write_group(cid)
        self._mcap.flush()
        self._file.flush()
        self._last_flush = now

    def close(self):
        with self._lock:
            if self._closed:
                return
            self._flush_locked(self._clock_ns())
            self._mcap.finish()
            self._file.close()
            self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


DECODED_SCHEMA = {
    "type": "object",
    "properties": {
        "direction": {"type": "string"}, "kind": {"type": "string"},
        "command": {"type": ["string", "null"]}, "hex": {"type": "string"},
        "fields": {"type": "object"}, "errors": {"type": "array", "items": {"type": "string"}},
    },
}

VIOLATION_SCHEMA = {
    "type": "object",
    "properties": {
        "rule": {"type": "string"}, "link": {"type": "string"}, "t": {"type": "number"},
        "direction": {"type": "string"}, "frame": {"type": "string"}, "detail": {"type": "string"},
        "command": {"type": ["string", "null"]}, "request": {"type": ["string", "null"]},
    },
}
