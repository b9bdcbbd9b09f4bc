"""Replay's fast path for an exchange that differs from every one before it: a request piece
and its answer piece, each one whole frame, judged by the grammar's generated decoders
(spec/compiled.py) without going through the stream decoders and the per-frame bookkeeping.

It only ever says "clean": the request decodes with no error, the answer is one the exchange
judge (spec/exchange.py) accepts for it (the success answer, wholly valid, or a FLAG the judge
allows) and came within the profile's timeout, each piece is exactly the frame the stream
decoder would cut. Anything else (and any doubt) goes the slow way, which reports it;
tests/test_captures.py and tests/test_replay_columns.py replay the same pieces both ways and
compare the reports.
"""
from __future__ import annotations

import numpy as np

from tetra_conformance.spec import Decoded
from tetra_conformance.spec.framing import BYTE_TIME, ETX, FLAG_VALUES, STX, frame_ascii_reply_fast


class ExchangeRules:
    """What the judge (SerialJudge) says of a clean request of each command, asked once per
    command: the bare FLAG answers it accepts, and whether it wants the success answer."""

    def __init__(self, judge):
        self.judge = judge
        self._flags: dict = {}
        self._success: dict = {}

    def _expect(self, code):
        # a request of `code` that decodes with no error: all the judge reads of it
        d = Decoded(b"", "request", code, self.judge.board, None, (), {}, True, ())
        return self.judge.expected_for(d)

    def flag_answers(self, code) -> frozenset:
        got = self._flags.get(code)
        if got is None:
            expect = self._expect(code)
            got = self._flags[code] = frozenset(
                raw for raw in map(frame_ascii_reply_fast, sorted(FLAG_VALUES))
                if self.judge.judge_frame(expect, raw).ok)
        return got

    def wants_success(self, code) -> bool:
        got = self._success.get(code)
        if got is None:
            got = self._success[code] = self._expect(code).what == "ok"
        return got


def clean_exchange_judge(grammar, board, timeout_s, requests, replies, rules: ExchangeRules):
    """-> judge(request, answer, t_ns, t2_ns): the command code if the exchange is clean, else
    None. `requests`/`replies` are the link's StreamDecoders (they say what a piece cuts to);
    `rules` what the exchange judge accepts."""
    clean_request = grammar.generated.clean_request
    clean_answer = grammar.generated.clean_answer  # the success answer, wholly valid
    rep_whole = replies.whole
    # requests.whole(q) for a piece while nothing is held: its one-request regex (stream.py)
    req_whole = requests._run[2] if requests._run is not None else (lambda q: None)
    ok_len = {code: cmd.ok_reply_len for code, cmd in grammar.commands[board].items()}
    flag_answers = _ByCode(rules.flag_answers)
    success = _ByCode(rules.wants_success)
    # Below this many ns between request and answer no float rounding can make it late (times
    # in seconds as floats lose a few microseconds at most, to the year 2286): skip the exact test
    surely_in_time_ns = int(timeout_s * 1e9) - 10_000
    # requests proved free of STX/ETX by clean_request itself: the one-request regex can only
    # agree (tests/test_grammar_properties.py), so it is asked only of the others
    text_only = {code for b, code in grammar.generated.text_only_requests if b == board}
    max_len = requests.max_frame_len

    def content(q, a):
        """The request's code if both pieces are clean frames, the answer one it may get."""
        code = clean_request(q, board)  # generated(q, board).command, without the Decoded
        if code is None or ((code not in text_only or len(q) > max_len)
                            and req_whole(q) is None):
            return None
        if a not in flag_answers[code] and (not success[code] or not rep_whole(a, ok_len.get(code))
                                            or not clean_answer(a, board, code)):
            return None
        return code

    def in_time(t, t2, a_len):
        if t2 - t > surely_in_time_ns:
            ts, t2s = t / 1e9, t2 / 1e9
            # the slow path's latency, the same float arithmetic (SerialReplay._reply)
            if max(0.0, min(t2s, t2s - a_len * BYTE_TIME) - ts) > timeout_s:
                return False
        return True

    def judge(q, a, t, t2):
        code = content(q, a)
        return code if code is not None and in_time(t, t2, len(a)) else None

    def clean_run(items, i, n, append):
        """Judge items[i], items[i + 1] ... as (request, answer) pairs while they are clean,
        appending each one's code; -> the index of the first item not judged clean."""
        while i + 1 < n:
            t, is_answer, q = items[i]
            t2, is_answer2, a = items[i + 1]
            if is_answer or not is_answer2:
                break
            code = content(q, a)
            if code is None or not in_time(t, t2, len(a)):
                break
            append(code)
            i += 2
        return i

    judge.run = clean_run
    judge.content, judge.in_time = content, in_time
    return judge


class _ByCode(dict):
    """code -> what `ask(code)` says, asked when first wanted."""

    def __init__(self, ask):
        super().__init__()
        self._ask = ask

    def __missing__(self, code):
        value = self[code] = self._ask(code)
        return value


class BulkExchanges:
    """judge() above, for many pieces at once (numpy, spec/bulk.py): which pieces begin a clean
    exchange (a request piece, then its answer piece). Where the templates cannot decide (a
    command they do not cover, an answer with a payload, an answer near the timeout) it asks
    judge() itself, once per distinct request and answer in a batch."""

    def __init__(self, grammar, board, timeout_s, requests, replies, judge):
        from tetra_conformance.spec.bulk import ASK, NOT_CLEAN, RequestChecker
        self.rules = ExchangeRules(judge)
        self.judge = clean_exchange_judge(grammar, board, timeout_s, requests, replies, self.rules)
        self.checker = RequestChecker(grammar, board)
        self.names = self.checker.names
        self._ask, self._not_clean = ASK, NOT_CLEAN
        text_only = {code for b, code in grammar.generated.text_only_requests if b == board}
        # the templates prove a piece is the one frame a capture decoder cuts only for these
        self._text_only = np.array([code in text_only for code in self.names] + [False])
        self._max_len = requests.max_frame_len
        self._surely_ns = int(timeout_s * 1e9) - 10_000   # as judge(): no float rounding can be late
        self._flag_rows = {}  # command index -> 256 bools: FLAG f's bare answer is clean

    def _flag_row(self, i):
        row = self._flag_rows.get(i)
        if row is None:
            ok = self.rules.flag_answers(self.names[i])
            row = self._flag_rows[i] = np.array([frame_ascii_reply_fast(f) in ok for f in range(256)])
        return row

    def verdicts(self, cols):
        """cols sorted by time -> (clean, code): clean[i] is True where pieces i and i + 1 are
        a clean exchange by the templates alone, False where they cannot be; code[i] the
        command's index, or ASK where judge() must be asked about the pair at i."""
        n = len(cols)
        ans, a = cols.ans, cols.buf.a
        code = np.full(n, self._not_clean, np.int32)
        req = np.flatnonzero(~ans)
        long_ = cols.lengths[req] > self._max_len
        code[req[long_]] = self._ask      # no template proves such a piece one frame
        code[req[~long_]] = self._request_codes(cols, req[~long_])
        templated = code >= 0
        code[templated & ~self._text_only[code]] = self._ask
        clean = np.zeros(n, bool)
        if n < 2:
            return clean, code
        pair = ~ans[:-1] & ans[1:] & (code[:-1] != self._not_clean)
        s, ln = cols.starts[1:], cols.lengths[1:]
        # a bare FLAG answer, its LRC right: STX, FLAG, ETX, LRC XOR to STX
        bare = (ln == 4) & (a[s] == STX) & (a[s + 2] == ETX) & (cols.xor[1:] == STX)
        flag_ok = np.zeros(n - 1, bool)
        asked = pair & bare & (code[:-1] >= 0)
        for i in np.flatnonzero(np.bincount(code[:-1][asked], minlength=len(self.names))):
            sel = asked & (code[:-1] == i)
            flag_ok[sel] = self._flag_row(int(i))[a[s[sel] + 1]]
        in_time = (cols.t[1:] - cols.t[:-1]) <= self._surely_ns
        clean[:-1] = pair & (code[:-1] >= 0) & flag_ok & in_time
        # what the templates left open goes to judge(): a pair that may still be clean
        open_ = pair & ~clean[:-1]
        code[:-1][open_] = self._ask
        return clean, code

    def _request_codes(self, cols, req):
        """The templates' verdicts on request pieces `req`."""
        return self.checker.codes(cols.buf, cols.starts[req], cols.lengths[req], xor=cols.xor[req])

    def ask(self, cols, i, memo):
        """judge() of the pair at i: the command's index or None. memo: the content verdicts
        of the batch, by (request, answer)."""
        q, a = cols.piece(i), cols.piece(i + 1)
        t, t2 = int(cols.t[i]), int(cols.t[i + 1])
        key = (q, a)
        got = memo.get(key, memo)
        if got is memo:
            got = memo[key] = self.judge.content(q, a)
        if got is None or not self.judge.in_time(t, t2, len(a)):
            return None
        return self.checker.index_of(got)
