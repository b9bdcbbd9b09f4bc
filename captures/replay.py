"""Replay a capture against the grammar: reassemble each stream into frames, decode them, pair
each request with its answer, and report every violation with its time and the frames around it.

Sans-I/O at the core: `SerialReplay` / `TcpReplay` take (time, direction, bytes) pieces and
collect violations; `replay_file` reads a capture and feeds them in time order.
"""
from __future__ import annotations

from bisect import bisect_right
from collections import Counter, deque
from dataclasses import dataclass, field

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar
from tetra_conformance.spec.framing import BYTE_TIME
from tetra_conformance.spec.grammar import GrammarError
from tetra_conformance.spec.tcp_module import KILL_TEXT, tcp_grammar

from . import layout
from .reader import CaptureError, Meta, Pieces, Stopped, read_capture


CLEAN_CACHE_MAX = 1 << 16  # distinct clean exchanges remembered per link (a saturated link
#                           repeats a few dozen; an honest capture of ever-new values, millions)

RULES = {
    "bad-lrc": "a frame whose LRC does not match",
    "malformed": "bytes that do not make a frame of the grammar (syntax, incomplete frame)",
    "unknown-command": "a request for a command the grammar (at this revision and profile) lacks",
    "out-of-range": "a value outside the range the grammar declares",
    "wrong-shape": "an answer that is not of the shape the request's command declares",
    "unanswered": "a request that got no answer before the next request or the end",
    "late-answer": "an answer that began after the profile's response timeout",
    "unsolicited-answer": "an answer with no request waiting for it",
    "stray-bytes": "bytes outside any frame",
}


@dataclass
class Violation:
    rule: str
    link: str
    t: float                  # seconds since the capture's first byte
    direction: str
    hex: str
    detail: str
    around: list = field(default_factory=list)   # frames before and after: {t, direction, hex}

    def to_json(self):
        return {"rule": self.rule, "link": self.link, "t": round(self.t, 6),
                "direction": self.direction, "frame": self.hex, "detail": self.detail,
                "around": self.around}


class _Context:
    """The frames around each violation: two before, one after. Kept as plain tuples (t in
    seconds, direction, raw); dicts are made only for a violation."""

    def __init__(self, link, t0):
        self.link = link
        self.t0 = t0
        self.recent = deque(maxlen=3)
        self.waiting: list[Violation] = []
        self.violations: list[Violation] = []

    def _entry(self, item):
        t, direction, raw = item
        return {"t": round(t - self.t0[0], 6), "direction": direction, "hex": raw.hex(" ")}

    def frame(self, t, direction, raw):
        item = (t, direction, raw)
        if self.waiting:
            entry = self._entry(item)
            for v in self.waiting:
                v.around.append(entry)
            self.waiting = []
        self.recent.append(item)

    def violate(self, rule, t, direction, raw, detail):
        before = list(self.recent)[:-1] if self.recent else []
        v = Violation(rule, self.link, t - self.t0[0], direction, raw.hex(" "), detail,
                      [self._entry(e) for e in before])
        self.violations.append(v)
        self.waiting.append(v)


def _framing_rule(e: FramingError) -> str:
    return "stray-bytes" if "stray" in e.reason else "malformed"


class SerialReplay:
    """One serial link: host_to_board requests, board_to_host answers."""

    def __init__(self, link, board, grammar, timeout_s, t0):
        self.board = board
        self.grammar = grammar
        self.timeout = timeout_s
        self.ctx = _Context(link, t0)
        self.requests = StreamDecoder("request", max_frame_len=4096)
        self.replies = StreamDecoder("reply", max_frame_len=4096, max_binary_len=0x2FFF)
        self.pending = None          # (time, code or None, raw) of the request awaiting an answer
        self.reply_first = None      # arrival of the first piece of the answer being read
        self.commands = Counter()
        # Fast path: (request piece, answer piece) -> (code, latest answer time in ns) for
        # exchanges already judged clean, each frame read in one piece. A saturated link repeats
        # a few dozen such exchanges; the slow path judges each new one once.
        self.clean: dict[tuple[bytes, bytes], tuple[str, int]] = {}
        self._candidate = None       # (request raw, violations so far) while an exchange may be clean
        self._timeout_ns = int(timeout_s * 1e9)

    def feed_batch(self, items):
        """items: [(ns, is_answer, bytes)] in time order."""
        clean, hits, ctx = self.clean, [], self.ctx
        req_dec, rep_dec = self.requests, self.replies
        i, n = 0, len(items)
        while i < n:
            if (self.pending is None and not req_dec._buf and not rep_dec._buf
                    and not ctx.waiting):
                start = i
                skipped_q = skipped_a = 0
                while i + 1 < n:
                    t, is_answer, data = items[i]
                    t2, is_answer2, data2 = items[i + 1]
                    if is_answer or not is_answer2:
                        break
                    e = clean.get((data, data2))
                    if e is None or t2 - t > e[1]:
                        break
                    hits.append(e[0])
                    skipped_q += len(data)
                    skipped_a += len(data2)
                    i += 2
                if i > start:
                    req_dec.skip(skipped_q)
                    rep_dec.skip(skipped_a)
                    for t, is_answer, data in items[max(start, i - 3):i]:  # as the slow path keeps them
                        ctx.recent.append((t / 1e9, "board_to_host" if is_answer else "host_to_board", data))
                    continue
            t, is_answer, data = items[i]
            self.feed(t / 1e9, "board_to_host" if is_answer else "host_to_board", data)
            i += 1
        if hits:
            self.commands.update(Counter(hits))

    def feed(self, t, direction, data):
        if direction == "host_to_board":
            idle = self.pending is None and not self.requests._buf and not self.replies._buf
            events = self.requests.feed(data, t)
            for e in events:
                self._request(e, t)
            self._candidate = (data, len(self.ctx.violations)) if (
                idle and len(events) == 1 and events[0].raw == data and self.pending) else None
        else:
            if self.reply_first is None:
                self.reply_first = t
            for e in self.replies.feed(data, t):
                self._reply(e, t)
            if not self.replies.pending:
                self.reply_first = None

    def _decode(self, raw, answer_to=None):
        try:
            return self.grammar.decode(raw, self.board, answer_to)
        except GrammarError as exc:
            return exc

    def _judge_frame(self, d, t, direction, raw, shape_rule="malformed"):
        if isinstance(d, Exception):
            self.ctx.violate("malformed", t, direction, raw, str(d))
            return False
        if not d.lrc_ok:
            self.ctx.violate("bad-lrc", t, direction, raw, "; ".join(d.errors))
            return False
        if d.errors:
            text = "; ".join(d.errors)
            rule = ("unknown-command" if "unknown command" in text or "no command" in text
                    else "out-of-range" if d.syntax_ok and "outside" in text else shape_rule)
            self.ctx.violate(rule, t, direction, raw, text)
            return False
        return True

    def _request(self, e, t):
        if isinstance(e, FramingError):
            self.ctx.violate(_framing_rule(e), t, "host_to_board", e.raw, e.reason)
            return
        raw = e.raw
        self.ctx.frame(t, "host_to_board", raw)
        if self.pending is not None:
            pt, code, praw = self.pending
            self.ctx.violate("unanswered", pt, "host_to_board", praw,
                             f"{code or 'request'} got no answer before the next request "
                             f"{(t - pt) * 1e3:.1f} ms later")
        d = self._decode(raw)
        code = None
        if not isinstance(d, Exception):
            code = d.command
            self.commands[code or "?"] += 1
        self._judge_frame(d, t, "host_to_board", raw)
        self.pending = (t, code, raw)
        cmd = self.grammar.commands[self.board].get(code) if code else None
        self.replies.expect(cmd.ok_reply_len if cmd is not None else None)

    def _reply(self, e, t):
        if isinstance(e, FramingError):
            self.ctx.violate(_framing_rule(e), t, "board_to_host", e.raw, e.reason)
            return
        raw = e.raw
        first = self.reply_first if self.reply_first is not None else t
        self.reply_first = t if self.replies.pending else None
        self.ctx.frame(t, "board_to_host", raw)
        if self.pending is None:
            self.ctx.violate("unsolicited-answer", t, "board_to_host", raw,
                             "an answer with no request waiting for it")
            self._judge_frame(self._decode(raw), t, "board_to_host", raw, "wrong-shape")
            return
        pt, code, _ = self.pending
        self.pending = None
        self.replies.expect(None)
        candidate, self._candidate = self._candidate, None
        # A pty read sees the answer at once; on a real line the first byte came a wire time
        # earlier than the last: judge the first byte, the moment the timeout is about.
        latency = max(0.0, min(first, t - len(raw) * BYTE_TIME) - pt)
        if latency > self.timeout:
            self.ctx.violate("late-answer", t, "board_to_host", raw,
                             f"answer to {code or 'the request'} began {latency * 1e3:.1f} ms after "
                             f"it, the profile allows {self.timeout * 1e3:.0f} ms")
        self._judge_frame(self._decode(raw, code), t, "board_to_host", raw, "wrong-shape")
        if (candidate is not None and candidate[1] == len(self.ctx.violations)
                and first == t and not self.replies._buf):
            # judged clean, the answer read in one piece: the same bytes again are clean too
            # unless later than this: the latest the answer's last piece may arrive
            if len(self.clean) < CLEAN_CACHE_MAX:  # traffic that never repeats must not grow it
                self.clean[(candidate[0], raw)] = (code, self._timeout_ns + int(len(raw) * BYTE_TIME * 1e9))

    def end(self, t):
        for e in self.requests.flush(t):
            self._request(e, t)
        for e in self.replies.flush(t):
            self._reply(e, t)
        if self.pending is not None:
            pt, code, praw = self.pending
            self.ctx.violate("unanswered", pt, "host_to_board", praw,
                             f"{code or 'request'} got no answer before the capture ends")
            self.pending = None


class TcpReplay:
    """One TCP connection: client_to_module requests, module_to_client responses (§6)."""

    def __init__(self, link, grammar, timeout_s, t0):
        self.grammar = grammar
        self.timeout = timeout_s
        self.ctx = _Context(link, t0)
        self.buf = {"client_to_module": b"", "module_to_client": b""}
        self.pending: deque = deque()   # (time, code, raw) awaiting a framed answer
        self.commands = Counter()

    def feed(self, t, direction, data):
        buf = self.buf[direction] + data
        if direction == "module_to_client" and KILL_TEXT.encode() in buf:
            buf = buf.replace(KILL_TEXT.encode(), b"", 1)
        while True:
            end = buf.find(b",XX")
            nak = buf.find(b"NAK") if direction == "module_to_client" else -1
            if nak >= 0 and (end < 0 or nak < end):
                end, cut = nak, nak + 3
            elif end >= 0:
                cut = end + 3
            else:
                break
            msg, buf = buf[:cut].strip(b" \r\n\t"), buf[cut:]
            self._message(t, direction, msg)
        if len(buf) > 4096:
            self.ctx.violate("malformed", t, direction, buf[:64], f"{len(buf)} bytes without an end marker")
            buf = b""
        self.buf[direction] = buf

    def feed_batch(self, items):
        for t, is_answer, data in items:
            self.feed(t / 1e9, "module_to_client" if is_answer else "client_to_module", data)

    def _message(self, t, direction, raw):
        self.ctx.frame(t, direction, raw)
        d = self.grammar.decode(raw)
        if direction == "client_to_module":
            if d.kind == "request" and d.command:
                self.commands[d.command] += 1
                cmd = self.grammar.commands.get(d.command)
                if cmd is not None and cmd.answers == "framed":
                    self.pending.append((t, d.command, raw))
            if d.errors:
                self._error(d, t, direction, raw)
            elif d.kind not in ("request", "kill"):
                self.ctx.violate("malformed", t, direction, raw, f"a {d.kind} message from the client")
            return
        if not self.pending:
            self.ctx.violate("unsolicited-answer", t, direction, raw, "a response with no request waiting")
            return
        pt, code, _ = self.pending.popleft()
        if t - pt > self.timeout:
            self.ctx.violate("late-answer", t, direction, raw,
                             f"response to {code} {(t - pt) * 1e3:.1f} ms after it, the profile "
                             f"allows {self.timeout * 1e3:.0f} ms")
        if d.kind == "nak":
            return
        if d.errors:
            self._error(d, t, direction, raw)
        elif d.command != code:
            self.ctx.violate("wrong-shape", t, direction, raw, f"a {d.command} response to a {code} request")

    def _error(self, d, t, direction, raw):
        text = "; ".join(d.errors)
        rule = "unknown-command" if "unknown command" in text else \
            "out-of-range" if "outside" in text else "malformed"
        self.ctx.violate(rule, t, direction, raw, text)

    def end(self, t):
        for direction, rest in self.buf.items():
            if rest.strip():
                self.ctx.violate("malformed", t, direction, rest[:64], "bytes without an end marker at the end")
        while self.pending:
            pt, code, raw = self.pending.popleft()
            self.ctx.violate("unanswered", pt, "client_to_module", raw, f"{code} got no response")


@dataclass
class ReplayReport:
    path: str
    meta: dict = field(default_factory=dict)
    frames: Counter = field(default_factory=Counter)      # per command
    violations: list = field(default_factory=list)
    stopped: Stopped | None = None
    messages: int = 0
    bytes: int = 0
    span_s: float = 0.0

    @property
    def by_rule(self):
        return Counter(v.rule for v in self.violations)

    def to_json(self):
        return {"file": self.path, "meta": self.meta, "messages": self.messages,
                "bytes": self.bytes, "span_s": round(self.span_s, 6),
                "frames_per_command": dict(sorted(self.frames.items())),
                "violations_per_rule": dict(sorted(self.by_rule.items())),
                "stopped": None if self.stopped is None else
                {"offset": self.stopped.offset, "reason": self.stopped.reason},
                "violations": [v.to_json() for v in self.violations]}


# Pieces of the two directions come in separate messages, each spanning up to WINDOW_S and
# written up to a window later: hold pieces until nothing older can still arrive.
REORDER_S = 4 * layout.WINDOW_S
_BATCH = 20000  # pieces held per link before a release is tried


def replay_file(path, profile, revision=None, max_violations=10000, fast=True) -> ReplayReport:
    """fast=False judges every exchange the slow way (the tests compare the two)."""
    report = ReplayReport(str(path))
    links: dict[str, object] = {}
    held: dict[str, list] = {}
    t0 = [None]
    last_t = 0
    newest = 0

    def link_for(name):
        r = links.get(name)
        if r is None:
            r = links[name] = _new_link(name)
        return r

    def _new_link(name):
        try:
            return _make_link(name)
        except ValueError as exc:  # GrammarError, TcpError: the metadata names what we lack
            raise CaptureError(f"{path}: {exc} (the capture's metadata says "
                               f"{report.meta}; give --revision)") from None

    def _make_link(name):
        rev = revision or report.meta.get("revision") or profile.revision
        if name.startswith("tcp"):
            tcp = profile.board("tcp")
            return TcpReplay(name, tcp_grammar(rev), tcp.get("response_timeout_ms", 1000) / 1000, t0)
        board = name if name in ("power", "drive") else report.meta.get("board", "drive")
        if board not in ("power", "drive"):
            raise ValueError(f"link {name!r} is no board this grammar knows")
        r = SerialReplay(name, board, serial_grammar(rev, profile),
                         profile.board(board).get("response_timeout_ms", 100) / 1000, t0)
        if not fast:
            r.clean = _NeverClean()
        return r

    def release(name, upto):
        items = held[name]
        items.sort()  # two sorted runs per window: a C merge
        cut = bisect_right(items, upto, key=_time)
        if cut:
            link_for(name).feed_batch(items[:cut])
            held[name] = items[cut:]

    for item in read_capture(path):
        if isinstance(item, Pieces):
            report.messages += 1
            if not item.pieces:
                continue
            items = held.setdefault(item.link, [])
            items.extend(item.pieces)
            report.bytes += sum(map(len, map(_data, item.pieces)))
            newest = max(newest, item.pieces[-1][0])
            if t0[0] is None:
                t0[0] = item.pieces[0][0] / 1e9
            if len(items) >= _BATCH:
                release(item.link, item.log_time - REORDER_S * 1e9)
        elif isinstance(item, Meta):
            report.meta.update(item.values)
        elif isinstance(item, Stopped):
            report.stopped = item
    for name in list(held):
        release(name, float("inf"))
    last_t = newest
    for r in links.values():
        r.end(last_t / 1e9)
        report.frames.update(r.commands)
        report.violations.extend(r.ctx.violations[:max_violations])
    if t0[0] is not None:
        report.span_s = last_t / 1e9 - t0[0]
    report.violations.sort(key=lambda v: (v.t, v.link))
    return report


class _NeverClean(dict):
    def __setitem__(self, key, value):
        pass


def _time(item):
    return item[0]


def _data(item):
    return item[2]
