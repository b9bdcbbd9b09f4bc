"""Sans-I/O framing of a TCP/IP module stream (§6): bytes in, in any pieces, messages out.

A request or framed response ends at its end marker `,XX`. A response may also be `NAK` or
KILL's unframed text (spec/tcp_module.py): those are whole messages only at the head of the
stream (after whitespace), so a map called NAKED inside a framed answer is not cut. Messages
are given stripped of the whitespace around them, with their stream offsets; bytes held longer
than `max_len` without an end marker are given up as an overflow (the server drops such a
client). Everything that cuts a TCP stream (the links, the server, replay, clientcheck, the
fuzz oracle and machines) uses this one.
"""
from __future__ import annotations

from dataclasses import dataclass

from .rules import Rule
from .tcp_module import END_MARKER, KILL_TEXT, NAK

WHITESPACE = b" \r\n\t"   # what the framer (and the module) skip between messages
_KILL = KILL_TEXT.strip().encode()
_KILL_FULL = KILL_TEXT.encode()
_WAIT = -1


@dataclass(frozen=True, slots=True)
class TcpMessage:
    raw: bytes          # stripped of surrounding whitespace
    offset: int         # stream offset where the message's bytes (whitespace included) began
    end: int            # stream offset after its last byte


@dataclass(frozen=True, slots=True)
class TcpOverflow:
    raw: bytes
    offset: int
    rule: Rule = Rule.OVERLONG

    @property
    def reason(self):
        return f"{len(self.raw)} bytes without an end marker"


class TcpFramer:
    def __init__(self, direction: str = "request", max_len: int = 4096):
        if direction not in ("request", "response"):
            raise ValueError(f"direction must be request or response, not {direction!r}")
        self.direction = direction
        self.max_len = max_len
        self._buf = b""
        self._base = 0

    @property
    def pending(self) -> bytes:
        return self._buf

    def feed(self, data: bytes) -> list:
        """-> TcpMessage for each whole message, TcpOverflow when too much is held."""
        buf = self._buf + data if self._buf else bytes(data)
        out, pos, n, base = [], 0, len(buf), self._base
        while True:
            head = pos
            while head < n and buf[head] in WHITESPACE:
                head += 1
            if head >= n:
                break
            cut = self._word(buf, pos, head, n)
            if cut == _WAIT:
                break
            if cut is None:
                end = buf.find(END_MARKER, head)
                if end < 0:
                    break
                cut = end + len(END_MARKER)
            out.append(TcpMessage(buf[head:cut].strip(WHITESPACE), base + pos, base + cut))
            pos = cut
        rest = buf[pos:]
        if len(rest) > self.max_len:
            out.append(TcpOverflow(rest, base + pos))
            pos, rest = n, b""
        self._buf = rest
        self._base = base + pos
        return out

    def _word(self, buf, pos, head, n):
        """A response that is a bare word (NAK, the KILL text): where it ends, _WAIT while the
        bytes so far could still become one, None when it is not one."""
        if self.direction != "response":
            return None
        if buf.startswith(_KILL_FULL, pos):
            return pos + len(_KILL_FULL)
        for word, at in ((NAK, head), (_KILL, head), (_KILL_FULL, pos)):
            if buf.startswith(word, at):
                return at + len(word)
        for word, at in ((NAK, head), (_KILL_FULL, pos), (_KILL, head)):
            if n - at < len(word) and word.startswith(buf[at:n]):
                return _WAIT
        return None

    def flush(self) -> bytes:
        """End of stream: what is held (no end marker yet), and forget it."""
        rest, self._buf = self._buf, b""
        self._base += len(rest)
        return rest


def split_messages(data: bytes, direction: str = "request") -> list[bytes]:
    """The whole messages of a complete byte string (a partial tail is left out)."""
    return [m.raw for m in TcpFramer(direction, max_len=len(data) + 1).feed(data)
            if isinstance(m, TcpMessage)]
