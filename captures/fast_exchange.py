"""Replay's fast path for an exchange that differs from every one before it: a request piece
and its answer piece, each one whole frame, judged by the grammar's generated decoders
(spec/compiled.py) without going through the stream decoders and the per-frame bookkeeping.

It only ever says "clean": the request and the answer decode with no error, the answer is of
the request's shape and came within the profile's timeout, each piece is exactly the frame the
stream decoder would cut. Anything else (and any doubt) goes the slow way, which reports it;
tests/test_captures.py replays the same captures both ways and compares the reports.
"""
from __future__ import annotations

from tetra_conformance.spec.framing import BYTE_TIME


def clean_exchange_judge(grammar, board, timeout_s, requests, replies):
    """-> judge(request, answer, t_ns, t2_ns): the command code if the exchange is clean, else
    None. `requests`/`replies` are the link's StreamDecoders (they say what a piece cuts to)."""
    generated = grammar.generated.generated
    clean_request = grammar.generated.clean_request
    clean_answer = grammar.generated.clean_answer  # generated(a, board, code) is not None
    rep_whole = replies.whole
    # requests.whole(q) for a piece while nothing is held: its one-request regex (stream.py)
    req_whole = requests._run[2] if requests._run is not None else (lambda q: None)
    ok_len = {code: cmd.ok_reply_len for code, cmd in grammar.commands[board].items()}
    flag_answers = {code: grammar.generated.clean_flag_answers[(board, code)]
                    for code in grammar.commands[board]}
    # Below this many ns between request and answer no float rounding can make it late (times
    # in seconds as floats lose a few microseconds at most, to the year 2286): skip the exact test
    surely_in_time_ns = int(timeout_s * 1e9) - 10_000
    # requests proved free of STX/ETX by clean_request itself: the one-request regex can only
    # agree (tests/test_grammar_properties.py), so it is asked only of the others
    text_only = {code for b, code in grammar.generated.text_only_requests if b == board}
    max_len = requests.max_frame_len

    def judge(q, a, t, t2):
        code = clean_request(q, board)  # generated(q, board).command, without the Decoded
        if code is None or ((code not in text_only or len(q) > max_len)
                            and req_whole(q) is None):
            return None
        if a not in flag_answers[code] and (not rep_whole(a, ok_len.get(code))
                                            or not clean_answer(a, board, code)):
            return None
        if t2 - t > surely_in_time_ns:
            ts, t2s = t / 1e9, t2 / 1e9
            # the slow path's latency, the same float arithmetic (SerialReplay._reply)
            if max(0.0, min(t2s, t2s - len(a) * BYTE_TIME) - ts) > timeout_s:
                return None
        return code

    def clean_run(items, i, n, append):
        """Judge items[i], items[i + 1] ... as (request, answer) pairs while they are clean,
        appending each one's code; -> the index of the first item not judged clean. The loop
        of replay's fast path with judge() inlined (a call per exchange is a tenth of its cost)."""
        while i + 1 < n:
            t, is_answer, q = items[i]
            t2, is_answer2, a = items[i + 1]
            if is_answer or not is_answer2:
                break
            code = clean_request(q, board)
            if code is None or ((code not in text_only or len(q) > max_len)
                                and req_whole(q) is None):
                break
            if a not in flag_answers[code] and (not rep_whole(a, ok_len.get(code))
                                                or not clean_answer(a, board, code)):
                break
            if t2 - t > surely_in_time_ns:
                ts, t2s = t / 1e9, t2 / 1e9
                if max(0.0, min(t2s, t2s - len(a) * BYTE_TIME) - ts) > timeout_s:
                    break
            append(code)
            i += 2
        return i

    judge.run = clean_run
    return judge
