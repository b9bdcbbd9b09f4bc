"""The evidence behind clientcheck's two rules about the order of a client's writes and reads
(sans-I/O): one-request-at-a-time (a request sent before the answer to the one before it came)
and reply-left-unread (a request sent with bytes of an earlier answer still unread).

Both fire only on what the link showed (reference_impl/pty_queues.py: `LinkSample`), never on
how long the client took: reading slowly is allowed.

- one-request-at-a-time: the request's first byte had reached the board before the board wrote
  the answer to the request before it: it came in the same read as that request's end
  (`same-read`), it was waiting in the board's input queue when the answer was written
  (`board-input-queue`, a pty), or no answer had been written yet (`no-answer-yet`). Excused
  where the board itself may have kept the client waiting its response timeout: the time from
  the board's last look at an empty input before that request to the moment the new request was
  known to be there bounds how long the client waited, and a client may give up after the
  timeout.
- reply-left-unread: bytes waiting in the client's input queue right after the board read the
  piece holding the request's first byte (`client-input-queue`, a pty). The board wrote nothing
  in between, and a queue only shrinks as the client reads: each such byte was written before
  the request came and was not read before the client sent it. Bytes the board wrote after the
  request had arrived, or later than its response timeout (a late board, a client that gave
  up), do not count. A write counts from when it was done (serial_server hands it over then):
  a board held up between deciding to answer and writing (a CPU or GIL wait on a loaded
  machine) answered late, and a client may have given up on it.

Both assume the kernel moves bytes between a pty's sides well within the response timeout (it
takes microseconds; no ioctl shows a move still pending). A later move mostly makes a check
miss; only a client that gave up on an answer the kernel held back past its own timeout, and
then sent on, could be blamed for it. Each violation carries the counts and the board's times
behind it (`Evidence.seen`), so one that should not have fired says what the board saw.
"""
from __future__ import annotations

from dataclasses import dataclass, field

KEEP_WRITTEN = 1 << 16  # bytes of the board's writes kept: more than a pty's queues can hold

# how a violation was observed: the JSON's `observed.how`, with what it means
HOW = {
    "same-read": "the request's first byte came in the same read as the end of the request "
                 "before it, before the board had answered that one",
    "board-input-queue": "the request's first byte was waiting in the board's input queue "
                         "(FIONREAD on the pty's master) when the board wrote the answer to the "
                         "request before it",
    "no-answer-yet": "the request came before the board had answered the one before it, sooner "
                     "than the response timeout",
    "client-input-queue": "answer bytes were waiting in the client's input queue (FIONREAD on a "
                          "descriptor of the pty's slave) right after the board read the "
                          "request's first byte",
}


@dataclass(frozen=True)
class Evidence:
    how: str      # a key of HOW
    detail: str   # what was seen, with the counts
    seen: dict | None = None  # the counts and the board's times behind it (the JSON's `seen`)

    def to_json(self):
        out = {"how": self.how, "detail": self.detail}
        if self.seen:
            out["seen"] = self.seen
        return out


@dataclass
class _Piece:             # one read of the board
    start: int            # offsets in the client's stream
    end: int
    t: float
    client_unread: int | None
    quiet_since: float | None
    tx_total: int         # bytes the board had written before this read
    why_not: str | None


@dataclass
class _Write:             # one write of the board
    start: int            # offsets in the board's stream
    end: int
    t: float              # when it was done (the board's clock)
    rx_seen: int          # client bytes known to have arrived before it
    codes: tuple          # the requests it answers
    prompt: bool          # done within the response timeout of the board's last empty look
                          # before them
    began: float | None = None  # when the board began it
    asked: float | None = None  # when the board read the request it answers (its end)
    quiet: float | None = None  # the board's last empty look before that request


@dataclass
class _Request:
    start: int
    end: int
    code: str
    owed: bool            # the board must answer it (spec.exchange)
    end_piece: _Piece     # the read that held its last byte
    answer: _Write | None = None


@dataclass
class LinkEvidence:
    """Only what a later request can need is kept (the reads since the last request's end, the
    writes a pty's queues can still hold), so a board left serving for days stays small."""
    response_timeout: float
    pieces: list = field(default_factory=list)
    writes: list = field(default_factory=list)
    last: _Request | None = None
    rx_total: int = 0
    tx_total: int = 0
    awaiting: list = field(default_factory=list)
    # what the report says about reply-left-unread
    unread_checked: int = 0     # requests after an answer whose client queue was counted
    unread_unshown: int = 0     # ... whose was not
    why_not: set = field(default_factory=set)

    # --- what the transport saw ---------------------------------------------------------------

    def read(self, t: float, data: bytes, link=None) -> None:
        self.pieces.append(_Piece(self.rx_total, self.rx_total + len(data), t,
                                  getattr(link, "client_unread", None),
                                  getattr(link, "quiet_since", None), self.tx_total,
                                  getattr(link, "why_not", None)))
        self.rx_total += len(data)

    def wrote(self, t: float, data: bytes, link=None) -> None:
        rx_seen = self.rx_total + (getattr(link, "board_unread", None) or 0)
        if self.awaiting:
            codes = tuple(r.code for r in self.awaiting)
            piece = self.awaiting[0].end_piece
        else:  # more of an answer, or the answer to bytes that made no request
            codes = (self.last.code,) if self.last else ("?",)
            piece = self.pieces[-1] if self.pieces else None
        prompt = piece is not None and piece.quiet_since is not None \
            and t - piece.quiet_since < self.response_timeout
        w = _Write(self.tx_total, self.tx_total + len(data), t, rx_seen, codes, prompt,
                   getattr(link, "write_began", None), piece.t if piece else None,
                   piece.quiet_since if piece else None)
        for r in self.awaiting:
            r.answer = w
        self.awaiting = []
        self.writes.append(w)
        self.tx_total += len(data)
        while self.writes and self.writes[0].end < self.tx_total - KEEP_WRITTEN:
            self.writes.pop(0)

    # --- a request the client sent ---------------------------------------------------------------

    def request(self, start: int, end: int, code: str, owed: bool):
        """-> (early, unread): the Evidence for one-request-at-a-time and for
        reply-left-unread on this request, each None where the link showed none."""
        first = self._piece_at(start)
        prev = self.last
        r = _Request(start, end, code, owed, self._piece_at(end - 1))
        early = self._early(prev, r, first) if prev is not None and prev.owed else None
        unread = None if early else self._unread(r, first)
        if owed:
            self.awaiting.append(r)
        self.last = r
        while self.pieces[0] is not r.end_piece:  # the next request starts after this one ends
            self.pieces.pop(0)
        return early, unread

    def _piece_at(self, offset: int) -> _Piece:
        for p in reversed(self.pieces):
            if p.start <= offset:
                return p
        return self.pieces[0]

    def _early(self, prev: _Request, r: _Request, first: _Piece) -> Evidence | None:
        ans = prev.answer
        if ans is None:
            known_by = first.t
            how = "same-read" if first is prev.end_piece else "no-answer-yet"
        elif r.start < ans.rx_seen:
            known_by = ans.t
            how = "same-read" if first is prev.end_piece else "board-input-queue"
        else:
            return None
        quiet = prev.end_piece.quiet_since
        waited = None if quiet is None else known_by - quiet
        if waited is not None and waited >= self.response_timeout:
            return None  # the board may have kept the client waiting: it may give up
        detail = f"sent before the answer to {prev.code} had come (§1): " + {
            "same-read": f"its first byte reached the board in the same read as the end of "
                         f"{prev.code}",
            "board-input-queue": f"its first byte was already in the board's input queue when "
                                 f"the board wrote the answer to {prev.code}",
            "no-answer-yet": f"it came {waited or 0:.3f} s at most after {prev.code}, before the "
                             f"board had answered it (response timeout "
                             f"{self.response_timeout:g} s)",
        }[how]
        return Evidence(how, detail)

    def _unread(self, r: _Request, p: _Piece) -> Evidence | None:
        if p.tx_total == 0:
            return None  # nothing written before it: nothing to check
        if p.client_unread is None:
            self.unread_unshown += 1
            if p.why_not:
                self.why_not.add(p.why_not)
            return None
        self.unread_checked += 1
        waiting = min(p.client_unread, p.tx_total)
        if waiting <= 0:
            return None
        # a queue is read from its front: what waits is the last `waiting` bytes written
        low = p.tx_total - waiting
        blamed = []  # (write, bytes of it still unread), latest first
        for w in reversed(self.writes):
            if w.end <= low:
                break
            n = min(w.end, p.tx_total) - max(w.start, low)
            if n > 0 and w.prompt and w.rx_seen <= r.start:
                blamed.append((w, n))
        if not blamed:
            return None
        blamed.reverse()
        n = sum(k for _, k in blamed)
        codes = list(dict.fromkeys(c for w, _ in blamed for c in w.codes))
        what_of = f"the answer to {codes[0]}" if len(codes) == 1 else \
            f"the answers to {', '.join(codes)}"
        whole = n == sum(w.end - w.start for w, _ in blamed)
        what = ("it probably stopped at the ETX and never read the LRC byte" if n == 1 else
                "it never read that answer" if whole and len(blamed) == 1 else
                "it never read those answers" if whole else
                "it did not read the whole answer")
        last = blamed[-1][0]
        return Evidence("client-input-queue",
                        f"{n} byte(s) of {what_of} were still in the client's "
                        f"input queue when the board read this request's first byte "
                        f"({p.client_unread} waiting): {what}; they arrive in front of the next "
                        f"answer and garble it (§8) [{_when(last, p, self.response_timeout)}]",
                        {"client_queue": p.client_unread, "unread": n,
                         "response_timeout_ms": _ms(self.response_timeout),
                         "request_read_s_after_answer": round(p.t - last.t, 6),
                         "answers": [_seen(w, k) for w, k in blamed]})


def _ms(seconds):
    return None if seconds is None else round(seconds * 1e3, 3)


def _seen(w: _Write, unread: int) -> dict:
    """A blamed write as the board's clock saw it (ms)."""
    return {"to": list(w.codes), "bytes": w.end - w.start, "unread": unread,
            "written_after_request_ms": _ms(None if w.asked is None else w.t - w.asked),
            "write_took_ms": _ms(None if w.began is None else w.t - w.began),
            "written_after_last_empty_look_ms": _ms(None if w.quiet is None else w.t - w.quiet)}


def _when(w: _Write, p: _Piece, timeout: float) -> str:
    """What the board's clock says of that answer: a violation tells how it was seen."""
    parts = []
    if w.asked is not None:
        parts.append(f"the board had written that answer {_ms(w.t - w.asked):g} ms after "
                     f"reading its request")
    if w.quiet is not None:
        parts.append(f"{_ms(w.t - w.quiet):g} ms after its last look at an empty input before "
                     f"it (response timeout {_ms(timeout):g} ms)")
    parts.append(f"and read this request {p.t - w.t:.3f} s after that write")
    return ", ".join(parts)
