"""A link's pieces as columns (numpy arrays): arrival times, direction, where each piece's
bytes lie in one buffer. Replay's fast path holds, sorts and judges pieces this way, many
thousands at once, and makes a Python tuple only of a piece the exact path must see.

The order of a replay is the order of `sorted()` over (time, is_answer, bytes) tuples; here it
is a stable sort by (time, is_answer), which is the same wherever no two pieces share both
(`has_ties` says where they do, and the caller sorts those as tuples).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tetra_conformance.spec.bulk import PAD, Bytes, frame_xor


@dataclass
class PieceColumns:
    t: np.ndarray          # arrival, ns (int64)
    ans: np.ndarray        # bool: board_to_host / module_to_client
    starts: np.ndarray     # where each piece's bytes start in buf
    lengths: np.ndarray
    buf: Bytes
    xor: np.ndarray        # each piece's bytes XORed together (an LRC test of a whole frame)

    def __len__(self):
        return len(self.t)

    @classmethod
    def from_blocks(cls, blocks) -> "PieceColumns":
        """captures.reader.Block messages, in the order read."""
        table = np.frombuffer(b"".join([b.table for b in blocks]), "<u4").reshape(-1, 2)
        counts = np.fromiter([b.count for b in blocks], np.int64, len(blocks))
        t = np.repeat(np.fromiter([b.log_time for b in blocks], np.int64, len(blocks)), counts)
        t += table[:, 0].astype(np.int64) * 1000
        ans = np.repeat(np.fromiter([b.is_answer for b in blocks], bool, len(blocks)), counts)
        return cls._packed(t, ans, table[:, 1].astype(np.int64),
                           b"".join([b.data for b in blocks] + [PAD]), padded=True)

    @classmethod
    def from_tuples(cls, items) -> "PieceColumns":
        """[(arrival ns, is_answer, bytes)]; OverflowError where a time does not fit an int64."""
        n = len(items)
        datas = [x[2] for x in items]
        t = np.array([x[0] for x in items], np.int64)
        ans = np.fromiter([x[1] for x in items], bool, n)
        datas.append(PAD)
        return cls._packed(t, ans, np.fromiter(map(len, datas[:-1]), np.int64, n), b"".join(datas),
                           padded=True)

    @classmethod
    def _packed(cls, t, ans, lengths, data, padded=False):
        starts = _starts_of(lengths)
        buf = Bytes(data, padded)
        return cls(t, ans, starts, lengths, buf, frame_xor(buf, starts, lengths))

    def take(self, idx) -> "PieceColumns":
        return PieceColumns(self.t[idx], self.ans[idx], self.starts[idx], self.lengths[idx],
                            self.buf, self.xor[idx])

    def sorted(self) -> "PieceColumns":
        return self.take(np.lexsort((self.ans, self.t)))

    def has_ties(self) -> bool:
        """Two pieces with the same time and direction (sorted: side by side)."""
        return bool(np.any((self.t[1:] == self.t[:-1]) & (self.ans[1:] == self.ans[:-1])))

    def upto(self, limit) -> int:
        """How many pieces (sorted) arrive at or before `limit` (a float, as replay's window
        computes it; compared exactly, as Python compares an int with a float)."""
        if limit == math.inf:
            return len(self)
        return int(np.searchsorted(self.t, math.floor(limit), side="right"))

    def compact(self) -> "PieceColumns":
        """The same pieces in their own buffer (a remainder held for later: the batch's
        buffer can go)."""
        packed = self.gathered()
        return PieceColumns(self.t, self.ans, _starts_of(self.lengths), self.lengths, packed,
                            self.xor)

    def gathered(self, idx=slice(None)) -> Bytes:
        """The bytes of pieces idx, back to back, as a buffer of their own."""
        starts, lengths = self.starts[idx], self.lengths[idx]
        gather = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths)
        gather += np.arange(len(gather))
        out = np.zeros(len(gather) + len(PAD), np.uint8)
        np.take(self.buf.a, gather, out=out[:len(gather)])
        return Bytes(out.data, padded=True)

    def piece(self, i) -> bytes:
        s = int(self.starts[i])
        return self.buf.a[s:s + int(self.lengths[i])].tobytes()

    def tuples(self, lo=0, hi=None) -> list:
        hi = len(self) if hi is None else hi
        t, ans = self.t[lo:hi].tolist(), self.ans[lo:hi].tolist()
        return [(t[k], ans[k], self.piece(lo + k)) for k in range(hi - lo)]


def _starts_of(lengths):
    starts = np.zeros(len(lengths), np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    return starts



def concat(parts) -> PieceColumns:
    """One PieceColumns of several (each packed in its own buffer), in order."""
    if len(parts) == 1:
        return parts[0]
    lengths = np.concatenate([p.lengths for p in parts])
    bufs = [p.buf.a[:p.buf.size] for p in parts]
    offsets = np.cumsum([0] + [len(b) for b in bufs[:-1]])
    starts = np.concatenate([p.starts + off for p, off in zip(parts, offsets)])
    buf = Bytes(np.concatenate(bufs + [np.zeros(len(PAD), np.uint8)]).data, padded=True)
    return PieceColumns(np.concatenate([p.t for p in parts]), np.concatenate([p.ans for p in parts]),
                        starts, lengths, buf, np.concatenate([p.xor for p in parts]))
