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

from tetra_conformance.spec import FramingError, serial_grammar
from tetra_conformance.spec.exchange import SerialJudge, TcpJudge, Timing
from tetra_conformance.spec.framing import BYTE_TIME
from tetra_conformance.spec.grammar import GrammarError
from tetra_conformance.spec.rules import Rule, first_rule
from tetra_conformance.spec.stream import capture_decoder
from tetra_conformance.spec.tcp_module import tcp_grammar
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpOverflow

from . import layout
from .fast_exchange import clean_exchange_judge
from .reader import CaptureError, Meta, Pieces, Stopped, read_capture


CLEAN_CACHE_MAX = 1 << 16  # distinct clean exchanges remembered per link (a saturated link
#                           repeats a few dozen; an honest capture of ever-new values, millions)
_DATA = itemgetter(2)  # a piece's bytes
CACHE_PROBE = 4096    # misses after which the cache's hit rate is looked at
CACHE_REST = 1 << 16  # exchanges judged without the cache when under 1 in 9 lookups hit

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
        # Fast path: (request piece, answer piece) -> (code, latest answer time in ns) for
        # exchanges already judged clean, each frame read in one piece. A saturated link repeats
        # a few dozen such exchanges; the slow path judges each new one once.
        self.clean: dict[tuple[bytes, bytes], tuple[str, int]] = {}
        self._candidate = None       # (request raw, violations so far) while an exchange may be clean
        self._timeout_ns = int(timeout_s * 1e9)
        # the latest answer a cached exchange is taken at without the exact test: the slow
        # path's latency is float seconds, which near the timeout (plus the answer's wire time)
        # may call late what integer ns would not; a cold cache (a time slice) would disagree
        self._cache_ok_ns = self._timeout_ns - 10_000
        self.latencies = None        # a list: (t, command, ms) of every answer (slow path only)
        self._cache_hits = self._cache_misses = 0
        self._cache_rest = 0         # exchanges to judge before the cache is asked again
        self._judge_clean = clean_exchange_judge(grammar, board, timeout_s, self.requests, self.replies)
        self._clean_run = self._judge_clean.run  # judge() over a run of pairs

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

    def feed_batch(self, items):
        """items: [(ns, is_answer, bytes)] in time order."""
        hits, ctx = [], self.ctx
        req_dec, rep_dec = self.requests, self.replies
        append = hits.append
        i, n = 0, len(items)
        while i < n:
            if (self.pending is None and not req_dec._buf and not rep_dec._buf
                    and not ctx.waiting):
                start = i
                # The cache of clean exchanges is asked only while it answers: on traffic that
                # differs frame to frame it never does, and asking and filling it is pure cost
                if self._cache_rest > 0:  # the same loop without the cache, kept tight
                    i = self._clean_run(items, i, n, append)
                    self._cache_rest -= (i - start) // 2
                else:
                    i = self._cached_run(items, i, n, append)
                skipped_q = sum(map(len, map(_DATA, items[start:i:2])))
                skipped_a = sum(map(len, map(_DATA, items[start + 1:i:2])))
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
            self.commands.update(hits)

    def _cached_run(self, items, i, n, append):
        """_clean_run, asking the cache of clean exchanges first; -> the index it stopped at.
        Gives the cache a rest when under 1 in 9 of CACHE_PROBE lookups hit."""
        clean, judge = self.clean, self._judge_clean
        hit_n = 0
        while i + 1 < n:
            t, is_answer, data = items[i]
            t2, is_answer2, data2 = items[i + 1]
            if is_answer or not is_answer2:
                break
            e = clean.get((data, data2))
            if e is not None and t2 - t <= e[1]:
                append(e[0])
                i += 2
                hit_n += 1
                continue
            code = judge(data, data2, t, t2)  # new bytes: the generated decoders
            if code is None:
                break
            if len(clean) >= CLEAN_CACHE_MAX:
                clean.clear()
            clean[(data, data2)] = (code, self._cache_ok_ns)
            append(code)
            i += 2
            self._cache_misses += 1
            if self._cache_misses >= CACHE_PROBE:
                if (self._cache_hits + hit_n) * 8 < self._cache_misses:
                    self._cache_rest = CACHE_REST  # useless here: rest a while
                    self._cache_hits = self._cache_misses = 0
                    return i
                self._cache_hits = self._cache_misses = hit_n = 0
        self._cache_hits += hit_n
        return i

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
        candidate, self._candidate = self._candidate, None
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
        if (candidate is not None and candidate[1] == len(self.ctx.violations)
                and first == t and not self.replies._buf):
            # judged clean, the answer read in one piece: the same bytes again are clean too
            # unless later than this: the latest the answer's last piece may arrive
            if len(self.clean) >= CLEAN_CACHE_MAX:  # distinct traffic would grow it without end
                self.clean.clear()
            self.clean[(candidate[0], raw)] = (code, self._cache_ok_ns)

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

    def feed(self, t, direction, data):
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

    def _response(self, d, t, direction, raw, pt, code, expect):
        if t - pt > self.timeout:
            self.ctx.violate(Rule.LATE_ANSWER, t, direction, raw,
                             f"response to {code} {(t - pt) * 1e3:.1f} ms after it, the profile "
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
            self.ctx.violate(Rule.UNANSWERED, pt, "client_to_module", raw, f"{code} got no response")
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
            r.clean = _NeverClean()
            r._judge_clean = lambda *_: None
            r._clean_run = lambda items, i, n, append: i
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
    held: dict[str, list] = {}
    t0 = [None]
    last_t = 0
    newest = 0

    make = LinkMaker(path, profile, revision, fast, timing, report.meta, t0)

    def link_for(name):
        r = links.get(name)
        if r is None:
            r = links[name] = make(name)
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
            report.bytes += item.nbytes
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
        if report.latencies is not None and r.latencies:
            report.latencies.extend((t, r.ctx.link, code, ms) for t, code, ms in r.latencies)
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
