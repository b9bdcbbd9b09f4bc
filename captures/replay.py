"""Replay a capture against the grammar: reassemble each stream into frames, decode them, pair
each request with its answer, and report every violation with its time and the frames around it.

Sans-I/O at the core: `SerialReplay` / `TcpReplay` take (time, direction, bytes) pieces and
collect violations; `replay_file` reads a capture and feeds them in time order.
"""
from __future__ import annotations

from bisect import bisect_right
from collections import Counter, deque
from dataclasses import dataclass, field
from operator import itemgetter

import numpy as np

from tetra_conformance.spec import FramingError, serial_grammar
from tetra_conformance.spec.bulk import ASK as _ASK
from tetra_conformance.spec.exchange import SerialJudge, TcpJudge, Timing
from tetra_conformance.spec.framing import BYTE_TIME
from tetra_conformance.spec.grammar import GrammarError
from tetra_conformance.spec.rules import Rule, first_rule
from tetra_conformance.spec.stream import capture_decoder
from tetra_conformance.spec.tcp_module import tcp_grammar
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpOverflow

from . import layout
from .columns import PieceColumns, concat
from .fast_exchange import BulkExchanges
from .reader import Block, CaptureError, Meta, Pieces, Stopped, read_capture


_DATA = itemgetter(2)  # a piece's bytes
COLUMNS_FROM = 32      # pieces fed at once from which they are judged as columns (numpy)

RULES = {
    Rule.BAD_LRC: "a frame whose LRC does not match",
    Rule.MALFORMED: "bytes that do not make a frame of the grammar (syntax, incomplete frame)",
    Rule.UNKNOWN_COMMAND: "a request for a command the grammar (at this revision and profile) lacks",
    Rule.OUT_OF_RANGE: "a value outside the range the grammar declares",
    Rule.WRONG_SHAPE: "an answer that is not the one the request must get (spec.exchange)",
    Rule.UNANSWERED: "a request that got no answer before the next request or the end",
    Rule.LATE_ANSWER: "an answer that began after the profile's response timeout",
    Rule.UNSOLICITED_ANSWER: "an answer with no request waiting for it",
    Rule.STRAY_BYTES: "bytes outside any frame",
}
# How replay names what spec.exchange and the grammar found (its report vocabulary).
_NAMED = (Rule.UNKNOWN_COMMAND, Rule.OUT_OF_RANGE)


@dataclass
class Violation:
    rule: str
    link: str
    t: float                  # seconds since the capture's first byte
    direction: str
    hex: str
    detail: str
    around: list = field(default_factory=list)   # frames before and after: {t, direction, hex}
    command: str | None = None   # the request's command (an answer: the one it answers)
    request: str | None = None   # an answer's request, hex

    def to_json(self):
        return {"rule": self.rule, "link": self.link, "t": round(self.t, 6),
                "direction": self.direction, "frame": self.hex, "detail": self.detail,
                "command": self.command, "request": self.request, "around": self.around}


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


def _framing_rule(e: FramingError) -> Rule:
    return Rule.STRAY_BYTES if e.rule is Rule.STRAY_BYTES else Rule.MALFORMED


class SerialReplay:
    """One serial link: host_to_board requests, board_to_host answers."""

    def __init__(self, link, board, grammar, timeout_s, t0):
        self.board = board
        self.grammar = grammar
        self.timeout = timeout_s
        self.ctx = _Context(link, t0)
        self.judge = SerialJudge(grammar, board, grammar.profile)
        self.requests = capture_decoder("request")
        self.replies = capture_decoder("reply")
        self.pending = None          # (time, code or None, raw, Expect) of the request awaiting an answer
        self.reply_first = None      # arrival of the first piece of the answer being read
        self.commands = Counter()
        self.latencies = None        # a list: (t, command, ms) of every answer (slow path only)
        # Fast path (captures/fast_exchange.py): an exchange whose request and answer are each
        # one whole clean frame, in time, is counted without the per-frame machinery; many at
        # once as columns (numpy), a few with the generated decoders. fast=False: never.
        self.fast = True
        self._bulk = BulkExchanges(grammar, board, timeout_s, self.requests, self.replies, self.judge)
        self._clean_run = self._bulk.judge.run  # judge() over a run of pairs

    def idle_key(self):
        """None unless between exchanges: no request waiting, no bytes held, no violation
        waiting for the frame after it. Then the only state the rest of the replay depends on:
        the frames kept for context. Two replays of one link with equal keys before the same
        piece go on identically from it (captures/slices.py stitches time slices there)."""
        if (self.pending is not None or self.requests._buf or self.replies._buf
                or self.replies._expect_len is not None or self.ctx.waiting):
            return None
        return tuple(self.ctx.recent)

    def held_bytes(self) -> bool:
        """Bytes of a frame not yet whole: what end() reports at the capture's last time."""
        return bool(self.requests._buf or self.replies._buf)

    def _idle(self):
        return (self.pending is None and not self.requests._buf and not self.replies._buf
                and not self.ctx.waiting)

    def feed_batch(self, items):
        """items: [(ns, is_answer, bytes)] in time order."""
        if self.fast and len(items) >= COLUMNS_FROM:
            try:
                cols = PieceColumns.from_tuples(items)
            except OverflowError:   # a time past an int64: piece by piece
                pass
            else:
                return self.feed_columns(cols)
        hits, ctx = [], self.ctx
        append = hits.append
        i, n = 0, len(items)
        while i < n:
            if self.fast and self._idle():
                start = i
                i = self._clean_run(items, i, n, append)
                if i > start:
                    self.requests.skip(sum(map(len, map(_DATA, items[start:i:2]))))
                    self.replies.skip(sum(map(len, map(_DATA, items[start + 1:i:2]))))
                    for t, is_answer, data in items[max(start, i - 3):i]:  # as the slow path keeps them
                        ctx.recent.append((t / 1e9, "board_to_host" if is_answer else "host_to_board", data))
                    continue
            t, is_answer, data = items[i]
            self.feed(t / 1e9, "board_to_host" if is_answer else "host_to_board", data)
            i += 1
        if hits:
            self.commands.update(hits)

    def feed_columns(self, cols):
        """The pieces of `cols` (captures/columns.py) in time order: the runs of clean
        exchanges the templates or judge() prove counted at once, every other piece fed."""
        n = len(cols)
        clean, code = self._bulk.verdicts(cols)
        not_clean = np.flatnonzero(~clean)
        by_parity = (not_clean[not_clean % 2 == 0], not_clean[not_clean % 2 == 1])
        counts = np.zeros(len(self._bulk.names), np.int64)
        memo, ask, ASK = {}, self._bulk.ask, _ASK
        t, ans, lengths = cols.t, cols.ans, cols.lengths
        ctx = self.ctx
        i = 0
        while i < n:
            if self._idle():
                start = end = i
                bad = by_parity[i & 1]
                while True:   # the run: clean pairs, and those judge() calls clean
                    k = np.searchsorted(bad, end)
                    j = int(bad[k]) if k < len(bad) else n
                    if j > end:
                        counts += np.bincount(code[end:j:2], minlength=len(counts))
                    end = j
                    if j + 1 < n and code[j] == ASK:
                        got = ask(cols, j, memo)
                        if got is not None:
                            counts[got] += 1
                            end = j + 2
                            continue
                    break
                if end > start:
                    self.requests.skip(int(lengths[start:end:2].sum()))
                    self.replies.skip(int(lengths[start + 1:end:2].sum()))
                    for p in range(max(start, end - 3), end):  # as the slow path keeps them
                        ctx.recent.append((int(t[p]) / 1e9, "board_to_host" if ans[p] else "host_to_board",
                                           cols.piece(p)))
                    i = end
                    continue
            self.feed(int(t[i]) / 1e9, "board_to_host" if ans[i] else "host_to_board", cols.piece(i))
            i += 1
        names = self._bulk.names
        self.commands.update({names[k]: int(counts[k]) for k in np.flatnonzero(counts)})

    def feed(self, t, direction, data):
        if direction == "host_to_board":
            for e in self.requests.feed(data, t):
                self._request(e, t)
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

    def _judge_frame(self, d, t, direction, raw, shape_rule=Rule.MALFORMED):
        if isinstance(d, Exception):
            self.ctx.violate(Rule.MALFORMED, t, direction, raw, str(d))
            return False
        if not d.lrc_ok:
            self.ctx.violate(Rule.BAD_LRC, t, direction, raw, "; ".join(d.errors))
            return False
        if d.errors:
            rule = first_rule(d.errors, _NAMED if d.syntax_ok else _NAMED[:1], shape_rule)
            self.ctx.violate(rule, t, direction, raw, "; ".join(d.errors))
            return False
        return True

    def _request(self, e, t):
        if isinstance(e, FramingError):
            self.ctx.violate(_framing_rule(e), t, "host_to_board", e.raw, e.reason)
            return
        raw = e.raw
        self.ctx.frame(t, "host_to_board", raw)
        if self.pending is not None:
            pt, code, praw, _ = self.pending
            self.ctx.violate(Rule.UNANSWERED, pt, "host_to_board", praw,
                             f"{code or 'request'} got no answer before the next request "
                             f"{(t - pt) * 1e3:.1f} ms later")
            self.ctx.violations[-1].command = code
        d = self._decode(raw)
        code = None
        if not isinstance(d, Exception):
            code = d.command
            self.commands[code or "?"] += 1
        seen = len(self.ctx.violations)
        self._judge_frame(d, t, "host_to_board", raw)
        for v in self.ctx.violations[seen:]:
            v.command = code
        expect = self.judge.expected_answer(e)
        # a request the profile answers with silence (a bad LRC, say) waits for nothing
        self.pending = (t, code, raw, expect) if expect.answers else None
        self.replies.expect(expect.fixed_len if expect.what == "ok" else None)

    def _reply(self, e, t):
        if isinstance(e, FramingError):
            self.ctx.violate(_framing_rule(e), t, "board_to_host", e.raw, e.reason)
            return
        raw = e.raw
        first = self.reply_first if self.reply_first is not None else t
        self.reply_first = t if self.replies.pending else None
        self.ctx.frame(t, "board_to_host", raw)
        if self.pending is None:
            self.ctx.violate(Rule.UNSOLICITED_ANSWER, t, "board_to_host", raw,
                             "an answer with no request waiting for it")
            self._judge_frame(self._decode(raw), t, "board_to_host", raw, Rule.WRONG_SHAPE)
            return
        pt, code, praw, expect = self.pending
        self.pending = None
        self.replies.expect(None)
        seen = len(self.ctx.violations)
        # A pty read sees the answer at once; on a real line the first byte came a wire time
        # earlier than the last: judge the first byte, the moment the timeout is about.
        latency = max(0.0, min(first, t - len(raw) * BYTE_TIME) - pt)
        for err in self.judge.timing_errors(Timing(latency)):
            self.ctx.violate(Rule.LATE_ANSWER, t, "board_to_host", raw,
                             f"answer to {code or 'the request'}: {err}")
        v = self.judge.judge_frame(expect, raw)
        if not v.ok:
            err = v.errors[0]
            rule = {Rule.BAD_LRC: Rule.BAD_LRC, Rule.MALFORMED_ANSWER: Rule.MALFORMED}.get(
                err.rule, err.rule if err.rule in _NAMED else Rule.WRONG_SHAPE)
            self.ctx.violate(rule, t, "board_to_host", raw, err.text)
        for v in self.ctx.violations[seen:]:  # the answer with its request, for the report
            v.command, v.request = code, praw.hex(" ")
        if self.latencies is not None:
            self.latencies.append((t - self.ctx.t0[0], code, latency * 1e3))

    def end(self, t):
        for e in self.requests.flush(t):
            self._request(e, t)
        for e in self.replies.flush(t):
            self._reply(e, t)
        if self.pending is not None:
            pt, code, praw, _ = self.pending
            self.ctx.violate(Rule.UNANSWERED, pt, "host_to_board", praw,
                             f"{code or 'request'} got no answer before the capture ends")
            self.ctx.violations[-1].command = code
            self.pending = None


class TcpReplay:
    """One TCP connection: client_to_module requests, module_to_client responses (§6)."""

    def __init__(self, link, grammar, timeout_s, t0, judge_profile=None):
        self.grammar = grammar
        self.timeout = timeout_s
        self.ctx = _Context(link, t0)
        self.judge = TcpJudge(grammar, judge_profile)
        self.framers = {"client_to_module": TcpFramer("request"),
                        "module_to_client": TcpFramer("response")}
        self.pending: deque = deque()   # (time, code, raw) awaiting a framed answer
        self.commands = Counter()
        self.latencies = None
        self.sent = None   # when the client's last piece came: the close-out rule's clock (§8)

    def feed(self, t, direction, data):
        requests = self.framers["client_to_module"]
        if self.judge.closes_out(requests.pending, self.sent, t):
            self._closed_out(self.sent + self.judge.partial_timeout, requests.flush())
        if direction == "client_to_module":
            self.sent = t
        for m in self.framers[direction].feed(data):
            if isinstance(m, TcpOverflow):
                self.ctx.violate(Rule.MALFORMED, t, direction, m.raw[:64], m.reason)
            elif direction == "module_to_client" and self.grammar.decode(m.raw).kind == "kill":
                continue  # KILL's unframed text answers no framed request
            else:
                self._message(t, direction, m.raw)

    def feed_batch(self, items):
        for t, is_answer, data in items:
            self.feed(t / 1e9, "module_to_client" if is_answer else "client_to_module", data)

    def idle_key(self):
        """As SerialReplay.idle_key: None while a request waits or a message is half read."""
        if self.pending or self.ctx.waiting or any(f.pending for f in self.framers.values()):
            return None
        return tuple(self.ctx.recent)

    def held_bytes(self) -> bool:
        return any(f.pending for f in self.framers.values())

    def _message(self, t, direction, raw):
        self.ctx.frame(t, direction, raw)
        d = self.grammar.decode(raw)
        if direction == "client_to_module":
            if d.kind == "request" and d.command:
                self.commands[d.command] += 1
            expect = self.judge.expected_answer(raw)
            if expect.what in ("framed", "nak"):
                self.pending.append((t, d.command, raw, expect))
            seen = len(self.ctx.violations)
            if d.errors:
                self._error(d, t, direction, raw)
            elif d.kind not in ("request", "kill"):
                self.ctx.violate(Rule.MALFORMED, t, direction, raw, f"a {d.kind} message from the client")
            for v in self.ctx.violations[seen:]:
                v.command = d.command
            return
        if not self.pending:
            self.ctx.violate(Rule.UNSOLICITED_ANSWER, t, direction, raw, "a response with no request waiting")
            return
        pt, code, praw, expect = self.pending.popleft()
        seen = len(self.ctx.violations)
        self._response(d, t, direction, raw, pt, code, expect)
        for v in self.ctx.violations[seen:]:  # the response with its request, for the report
            v.command, v.request = code, praw.hex(" ")
        if self.latencies is not None:
            self.latencies.append((t - self.ctx.t0[0], code, (t - pt) * 1e3))

    def _closed_out(self, t, raw):
        """The module closed out a request left unfinished at `t` (§8), as the fuzz oracle
        expects it to: the client's partial is dropped, and a NAK is due for it."""
        direction = "client_to_module"
        self.ctx.frame(t, direction, raw)
        self.ctx.violate(Rule.MALFORMED, t, direction, raw[:64],   # (replay's name: RULES)
                         f"a request left unfinished for {self.judge.partial_timeout * 1e3:.0f} ms "
                         f"(profile: partial_request_ms): the module closes it out with NAK (§8)")
        self.pending.append((t, None, raw, self.judge.closed_out()))

    def _response(self, d, t, direction, raw, pt, code, expect):
        if t - pt > self.timeout:
            self.ctx.violate(Rule.LATE_ANSWER, t, direction, raw,
                             f"response to {code or 'the request'} {(t - pt) * 1e3:.1f} ms after it, the profile "
                             f"allows {self.timeout * 1e3:.0f} ms")
        v = self.judge.judge_message(expect, raw)
        if v.ok:
            return
        if d.errors:
            self._error(d, t, direction, raw)
        else:
            self.ctx.violate(Rule.WRONG_SHAPE, t, direction, raw,
                             f"a {d.command or d.kind} response to a {code or 'malformed'} request: "
                             f"{v.errors[0]}")

    def _error(self, d, t, direction, raw):
        self.ctx.violate(first_rule(d.errors, _NAMED, Rule.MALFORMED), t, direction, raw,
                         "; ".join(d.errors))

    def end(self, t):
        for direction, framer in self.framers.items():
            rest = framer.flush()
            if rest.strip():
                self.ctx.violate(Rule.MALFORMED, t, direction, rest[:64], "bytes without an end marker at the end")
        while self.pending:
            pt, code, raw, _ = self.pending.popleft()
            self.ctx.violate(Rule.UNANSWERED, pt, "client_to_module", raw, f"{code or 'the request'} got no response")
            self.ctx.violations[-1].command = code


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
    latencies: list | None = None   # with timing=True: (t, link, command, ms) of every answer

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


class LinkMaker:
    """The replay of one link, made when its first piece comes: a board's or a TCP
    connection's, at the revision given, else the capture's metadata's, else the profile's."""

    def __init__(self, path, profile, revision, fast, timing, meta: dict, t0: list):
        self.path, self.profile, self.revision = path, profile, revision
        self.fast, self.timing, self.meta, self.t0 = fast, timing, meta, t0

    def __call__(self, name):
        try:
            return self._make(name)
        except ValueError as exc:  # GrammarError, TcpError: the metadata names what we lack
            raise CaptureError(f"{self.path}: {exc} (the capture's metadata says "
                               f"{self.meta}; give --revision)") from None

    def _make(self, name):
        profile, meta, timing = self.profile, self.meta, self.timing
        board_ = "tcp" if name.startswith("tcp") else (name if name in ("power", "drive")
                                                         else meta.get("board", "drive"))
        rev = self.revision or meta.get("revision") or profile.revision_for(board_)
        if name.startswith("tcp"):
            r = TcpReplay(name, tcp_grammar(rev), profile.timing("tcp").response_timeout, self.t0, profile)
            r.latencies = [] if timing else None
            return r
        board = name if name in ("power", "drive") else meta.get("board", "drive")
        if board not in ("power", "drive"):
            raise ValueError(f"link {name!r} is no board this grammar knows")
        r = SerialReplay(name, board, serial_grammar(rev, profile),
                         profile.timing(board).response_timeout, self.t0)
        if not self.fast:
            r.fast = False
        if timing:
            r.latencies = []
        return r


def replay_file(path, profile, revision=None, max_violations=10000, fast=True,
               timing=False) -> ReplayReport:
    """fast=False judges every exchange the slow way (the tests compare the two); timing=True
    (implies the slow way) keeps every answer's latency in report.latencies, for plots."""
    fast = fast and not timing
    report = ReplayReport(str(path), latencies=[] if timing else None)
    links: dict[str, object] = {}
    held: dict[str, _Held] = {}
    t0 = [None]
    newest = 0

    make = LinkMaker(path, profile, revision, fast, timing, report.meta, t0)

    def link_for(name):
        r = links.get(name)
        if r is None:
            r = links[name] = make(name)
        return r

    # messages are read as Blocks (their pieces cut later, many at once, captures/columns.py)
    for item in read_capture(path, blocks=fast):
        if isinstance(item, Block):
            report.messages += 1
            if not item.count:
                continue
            first, last, count = item.first, item.last, item.count
        elif isinstance(item, Pieces):
            report.messages += 1
            if not item.pieces:
                continue
            first, last, count = item.pieces[0][0], item.pieces[-1][0], len(item.pieces)
        elif isinstance(item, Meta):
            report.meta.update(item.values)
            continue
        elif isinstance(item, Stopped):
            report.stopped = item
            continue
        else:
            continue
        h = held.get(item.link)
        if h is None:
            h = held[item.link] = _Held()
        h.add(item, count)
        report.bytes += item.nbytes
        newest = max(newest, last)
        if t0[0] is None:
            t0[0] = first / 1e9
        if h.count >= _BATCH:
            h.release(item.link, link_for, fast, item.log_time - REORDER_S * 1e9)
    for name, h in held.items():
        h.release(name, link_for, fast, float("inf"))
    last_t = newest
    for r in links.values():
        r.end(last_t / 1e9)
        report.frames.update(r.commands)
        report.violations.extend(r.ctx.violations[:max_violations])
        if report.latencies is not None and r.latencies:
            report.latencies.extend((t, r.ctx.link, code, ms) for t, code, ms in r.latencies)
    if t0[0] is not None:
        report.span_s = last_t / 1e9 - t0[0]
    report.violations.sort(key=lambda v: (v.t, v.link))
    return report


class _Held:
    """A link's pieces read but not yet replayed (a later message may hold earlier pieces):
    Blocks and a remainder as columns, or (where columns cannot be used) tuples."""

    def __init__(self):
        self.parts: list = []
        self.count = 0

    def add(self, item, count):
        self.parts.append(item)
        self.count += count

    def release(self, name, link_for, fast, upto):
        """Feed link `name` (made by link_for when it first gets a piece) every piece at or
        before `upto`, in time order; hold the rest."""
        parts = self.parts
        if not parts:
            return
        serial = not name.startswith("tcp")   # as LinkMaker tells them apart
        if fast and serial and all(isinstance(p, (Block, PieceColumns)) for p in parts):
            rest = [p for p in parts if isinstance(p, PieceColumns)]
            blocks = [p for p in parts if isinstance(p, Block)]
            cols = concat(rest + ([PieceColumns.from_blocks(blocks)] if blocks else [])).sorted()
            if not cols.has_ties():
                cut = cols.upto(upto)
                if cut:
                    link_for(name).feed_columns(cols.take(slice(0, cut)))
                left = cols.take(slice(cut, None)).compact() if cut < len(cols) else None
                self.parts = [left] if left is not None else []
                self.count = len(cols) - cut
                return
            parts = [cols]
        items = []
        for p in parts:
            items += p.tuples() if isinstance(p, PieceColumns) else p if isinstance(p, list) else p.pieces
        items.sort()  # two sorted runs per window: a C merge
        cut = bisect_right(items, upto, key=_time)
        if cut:
            link_for(name).feed_batch(items[:cut])
        self.parts = [items[cut:]] if cut < len(items) else []
        self.count = len(items) - cut


def _time(item):
    return item[0]


def _data(item):
    return item[2]
