"""Sans-I/O stream reassembly: bytes in, in any chunks, frames and framing errors out.

Goals: take bytes as a serial port delivers them (one at a time, many frames at once, noise
between frames) and cut them into the frame shapes of spec/framing.py in O(n), without ever
raising on input. Plan: keep one buffer; find STX; look at the byte after it to learn the shape
(spec.grammar._classify); cut ASCII frames at ETX + LRC, binary frames by NUM (never at the first
0x03, which may be data, §2.3), BV frames by their fixed length. A new STX inside an ASCII frame
restarts the frame (§7, the reference behaviour). Time is optional and injected: with it, a
partial frame older than the inter-byte timeout is dropped.

The decoder does not judge LRC or fields; spec.grammar.SerialGrammar.decode does, frame by frame.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from itertools import accumulate, repeat
from typing import NamedTuple

from .framing import BV_REPLY_LEN, BV_REQUEST_LEN
from .rules import Rule

STX = 0x02
ETX = 0x03
MAX_BINARY_DATA = 0x2FFF  # NUM_H must stay below 0x30 or it would read as a FLAG


class Frame(NamedTuple):  # a tuple: made three times faster than a frozen dataclass
    raw: bytes
    offset: int        # stream offset of its STX
    time: float | None = None


@dataclass(frozen=True, slots=True)
class FramingError:
    reason: str
    raw: bytes         # the bytes given up
    offset: int
    time: float | None = None
    rule: Rule = Rule.MALFORMED   # what kind of framing error (told apart by this, not `reason`)

    def __str__(self):
        return f"stream byte {self.offset}: {self.reason} ({self.raw[:16].hex(' ')}" \
               f"{' ...' if len(self.raw) > 16 else ''})"


Event = Frame | FramingError


class StreamDecoder:
    def __init__(self, direction: str = "any", max_frame_len: int = 64,
                 inter_byte_timeout: float | None = None, max_binary_len: int = 2048):
        if direction not in ("request", "reply", "any"):
            raise ValueError(f"direction must be request, reply or any, not {direction!r}")
        self.direction = direction
        self.max_frame_len = max_frame_len
        self.inter_byte_timeout = inter_byte_timeout
        self.max_binary_len = max_binary_len  # longest binary reply: IC/IV's 500 words
        self._buf = b""
        self._base = 0          # stream offset of _buf[0]
        self._last_time = None
        self._expect_len = None  # fixed length of the next reply, when a request told us
        # requests back to back are cut by one C-level regex match each (what the loop below
        # would cut them to, see _request_run); the loop takes over at anything else
        self._run = _request_run(max_frame_len) if direction != "reply" else None

    @property
    def pending(self) -> bytes:
        """Bytes held waiting for the rest of a frame."""
        return self._buf

    def skip(self, n: int):
        """Count n bytes that someone else framed (a replay's fast path for exchanges it has
        already judged), so later offsets stay true. Only between frames."""
        assert not self._buf, "skip() inside a frame"
        self._base += n

    def whole(self, data: bytes, expect: int | None = None) -> bool:
        """Would feed(data), with nothing held and `expect` given, give one Frame, all of data?
        A replay's fast path asks before judging a piece without feeding it. False also where
        the answer needs more thought (a possible BV reply seen without its request)."""
        n = len(data)
        if n < 4 or data[0] != STX or self._buf:
            return False
        b1 = data[1]
        if b1 >= 0x41:
            return self._run is not None and self._run[2](data) is not None
        if self.direction == "request":
            return False
        if b1 < 0x30:
            return ((b1 << 8) | data[2]) <= self.max_binary_len and n == ((b1 << 8) | data[2]) + 5 \
                and data[n - 2] == ETX
        if b1 > 0x3F:
            return False
        if expect is not None and b1 == 0x30:
            return n == expect and data[n - 2] == ETX
        if (expect is None and b1 == 0x30 and n >= BV_REPLY_LEN) or n - 2 >= self.max_frame_len:
            return False
        return data.find(b"\x03", 1) == n - 2 and data.find(b"\x02", 1, n - 2) < 0

    def expect(self, length: int | None):
        """Reply direction: the next reply frame, if its FLAG is OK (0x30), is `length` bytes
        (BV's 16, AA's 12 ...); set by whoever saw the request. None forgets it."""
        self._expect_len = length

    def feed(self, data: bytes, now: float | None = None) -> list[Event]:
        events: list[Event] = []
        if (now is not None and self._buf and self._last_time is not None
                and self.inter_byte_timeout is not None
                and now - self._last_time > self.inter_byte_timeout):
            events.append(FramingError("partial frame dropped after the inter-byte timeout",
                                       self._buf, self._base, now, Rule.PARTIAL_DROPPED))
            self._base += len(self._buf)
            self._buf = b""
        if data:
            self._last_time = now
        buf = self._buf + data if self._buf else bytes(data)
        pos = 0
        n = len(buf)
        base = self._base
        find = buf.find
        run = self._run
        while pos < n:
            if run is not None:
                m = run[0](buf, pos)
                if m is not None:  # a run of whole requests: cut in C, one tuple each
                    end = m.end()
                    raws = run[1](buf, pos, end)
                    events += map(_new_tuple, repeat(Frame), zip(
                        raws, accumulate(map(len, raws[:-1]), initial=base + pos), repeat(now)))
                    pos = end
                    continue
            if buf[pos] != STX:
                start = find(b"\x02", pos)
                end = n if start < 0 else start
                events.append(FramingError(f"{end - pos} stray byte(s) outside a frame",
                                           buf[pos:end], base + pos, now, Rule.STRAY_BYTES))
                pos = end
                continue
            if n - pos < 2:
                break
            b1 = buf[pos + 1]
            if b1 >= 0x41 and self.direction != "reply":
                cut = self._cut_request(buf, pos, n, b1, events, base, now)
            elif 0x30 <= b1 <= 0x3F and self.direction != "request":
                cut = self._cut_flag_reply(buf, pos, n, events, base, now)
            elif b1 < 0x30 and self.direction != "request":
                cut = self._cut_binary(buf, pos, n, events, base, now)
            else:
                events.append(FramingError(f"byte 0x{b1:02X} after STX starts no {self.direction} frame",
                                           buf[pos:pos + 1], base + pos, now))
                cut = pos + 1
            if cut is None:      # need more bytes
                break
            pos = cut
        self._buf = buf[pos:]
        self._base = base + pos
        return events

    def flush(self, now: float | None = None) -> list[Event]:
        """End of stream: whatever is held is an incomplete frame."""
        if not self._buf:
            return []
        err = FramingError("incomplete frame at end of stream", self._buf, self._base, now,
                           Rule.INCOMPLETE)
        self._base += len(self._buf)
        self._buf = b""
        return [err]

    # Each cutter returns the position after what it consumed, or None to wait for more bytes.

    def _cut_request(self, buf, pos, n, b1, events, base, now):
        if buf[pos + 1:pos + 3] == b"BV":
            end = pos + BV_REQUEST_LEN  # binary payload: length, not ETX, ends it
            if end > n:
                return None
            if buf[end - 2] != ETX:
                events.append(FramingError("BV request without ETX at byte 7", buf[pos:pos + 1],
                                           base + pos, now))
                return pos + 1
            events.append(Frame(buf[pos:end], base + pos, now))
            return end
        return self._cut_ascii(buf, pos, n, events, base, now)

    def _cut_flag_reply(self, buf, pos, n, events, base, now):
        want = self._expect_len
        if want is not None and buf[pos + 1] == 0x30:
            end = pos + want
            if end > n:
                return None
            if buf[end - 2] == ETX:
                self._expect_len = None
                events.append(Frame(buf[pos:end], base + pos, now))
                return end
        elif want is None and n - pos >= BV_REPLY_LEN and buf[pos + 1] == 0x30 and \
                buf[pos + 14] == ETX and _xor(buf, pos + 1, pos + 15) == buf[pos + 15]:
            # A BV reply seen without its request: binary bytes may hold 0x03, so prefer the
            # 16-byte reading when it checks and the ETX-cut reading does not.
            etx = buf.find(b"\x03", pos + 1, pos + 15)
            if etx < 0 or etx + 1 >= n or _xor(buf, pos + 1, etx + 1) != buf[etx + 1]:
                events.append(Frame(buf[pos:pos + BV_REPLY_LEN], base + pos, now))
                return pos + BV_REPLY_LEN
        self._expect_len = None
        return self._cut_ascii(buf, pos, n, events, base, now)

    def _cut_ascii(self, buf, pos, n, events, base, now):
        limit = min(n, pos + self.max_frame_len)
        etx = buf.find(b"\x03", pos + 1, limit)
        stx = buf.find(b"\x02", pos + 1, etx if etx >= 0 else limit)
        if stx >= 0:
            events.append(FramingError("new STX inside a frame: the partial frame is dropped",
                                       buf[pos:stx], base + pos, now, Rule.RESTARTED))
            return stx
        if etx < 0:
            if n - pos >= self.max_frame_len:
                events.append(FramingError(f"no ETX within {self.max_frame_len} bytes",
                                           buf[pos:limit], base + pos, now, Rule.OVERLONG))
                return limit
            return None
        if etx + 1 >= n:
            return None
        events.append(Frame(buf[pos:etx + 2], base + pos, now))
        return etx + 2

    def _cut_binary(self, buf, pos, n, events, base, now):
        if n - pos < 3:
            return None
        num = (buf[pos + 1] << 8) | buf[pos + 2]
        if num > self.max_binary_len:
            events.append(FramingError(f"binary frame: NUM {num} is longer than any reply "
                                       f"({self.max_binary_len})", buf[pos:pos + 3], base + pos, now,
                                       Rule.OVERLONG))
            return pos + 1
        end = pos + num + 5
        if end > n:
            return None
        if buf[end - 2] != ETX:
            events.append(FramingError(f"binary frame: NUM {num} puts ETX at byte {num + 3}, "
                                       f"found 0x{buf[end - 2]:02X}", buf[pos:pos + 3], base + pos, now,
                                       Rule.BAD_LENGTH))
            return pos + 1
        events.append(Frame(buf[pos:end], base + pos, now))
        return end


_new_tuple = tuple.__new__  # Frame(...) without its Python-level __new__


@lru_cache(maxsize=16)
def _request_run(max_frame_len: int):
    """(match of a run of whole requests at pos, findall of the requests in it, fullmatch of
    one request), each request
    as _cut_request cuts it: a BV request by its 9 bytes with ETX at byte 7; any other by its
    first ETX, within max_frame_len bytes, with no STX before it, and the LRC byte after it.
    One request matches in one way only, so findall over the run gives the run's frames."""
    if max_frame_len < 4:
        return None
    one = (rb"\x02(?:[\x41\x43-\xff]|B(?!V))[^\x02\x03]{0,%d}\x03[\x00-\xff]"
           rb"|\x02BV[\x00-\xff]{4}\x03[\x00-\xff]" % (max_frame_len - 3))
    frame = re.compile(one, re.S)
    return re.compile(rb"(?:%s)+" % one, re.S).match, frame.findall, frame.fullmatch


def _xor(buf, start, stop):
    x = 0
    for b in buf[start:stop]:
        x ^= b
    return x


def capture_decoder(direction: str, **kw) -> StreamDecoder:
    """A decoder for reading what others sent (replay, the recorder, the fuzz oracle's view of
    answers): it accepts frames as long as the framing itself allows (binary NUM up to
    MAX_BINARY_DATA), so an over-long answer is judged by the grammar, not lost by the cutter."""
    kw.setdefault("max_frame_len", 4096)
    if direction != "request":
        kw.setdefault("max_binary_len", MAX_BINARY_DATA)
    return StreamDecoder(direction, **kw)


def split_frames(data: bytes, direction: str = "any", **kw) -> list[Event]:
    """Every event in a complete byte string, including an incomplete tail."""
    dec = StreamDecoder(direction, **kw)
    return dec.feed(data) + dec.flush()
