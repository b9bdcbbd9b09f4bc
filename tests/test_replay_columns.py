"""Replay's columns path (many pieces judged at once with numpy: captures/columns.py,
captures/fast_exchange.BulkExchanges) against the generated decoders' path and the exact one:
fed the same pieces, a link ends in the same state with the same report. A seeded fault in the
columns path makes the comparison fail."""
import pytest
from hypothesis import Phase, given, settings, strategies as st

from tetra_conformance.captures import fast_exchange
from tetra_conformance.captures.columns import PieceColumns
from tetra_conformance.captures.replay import SerialReplay
from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.spec.framing import frame_ascii_reply_fast, lrc

import capture_traffic

PROFILE = default_profile()
G = serial_grammar(PROFILE.revision, PROFILE)
TIMEOUT_S = PROFILE.timing("drive").response_timeout
T0 = 1_700_000_000 * 10**9


PAIRS = capture_traffic.PAIRS["drive"]   # what our board answers to every command
ANY_ANSWER = [a for _, a in PAIRS]


@st.composite
def exchange(draw):
    """A request and its answer as our board gives them, or with either changed: a value
    out of range or junk (its LRC right again), a bad LRC, a byte dropped; the answer of
    another command, a bare FLAG, a few random bytes."""
    q, a = draw(st.sampled_from(PAIRS))
    how = draw(st.integers(0, 7))
    if how == 1:
        body = q[1:-2] + draw(st.sampled_from([b"9", b"0", b"-", b";", b"+", b" ", b"99999"]))
        q = b"\x02" + body + bytes((3, lrc(body) ^ 3))
    elif how == 2:
        q = q[:-1] + bytes([q[-1] ^ 1])
    elif how == 3:
        i = draw(st.integers(0, len(q) - 1))
        q = q[:i] + q[i + 1:]
    how = draw(st.integers(0, 5))
    if how == 1:
        a = draw(st.sampled_from(ANY_ANSWER))
    elif how == 2:
        a = frame_ascii_reply_fast(draw(st.integers(0x2E, 0x40)))
    elif how == 3:
        a = draw(st.binary(min_size=1, max_size=6))
    return q, a


# gaps: back to back, at the timeout's edge (its float test), late, a long pause
GAP_NS = st.one_of(st.integers(0, 3_000_000), st.integers(0, 3_000_000),
                   st.integers(int(TIMEOUT_S * 1e9) - 20_000,
                                                          int(TIMEOUT_S * 1e9) + 2_000_000),
                   st.just(5 * 10**9))


@st.composite
def pieces(draw):
    """A link's pieces in time order: mostly request, answer; sometimes one alone."""
    out, t = [], T0
    for _ in range(draw(st.integers(1, 30))):
        q, a = draw(exchange())
        t += draw(GAP_NS)
        if draw(st.integers(0, 9)):
            out.append((t, False, q))
            t += draw(GAP_NS)
            if draw(st.integers(0, 9)):
                out.append((t, True, a))
        else:
            out.append((t, True, a))
    return out


def _link():
    return SerialReplay("drive", "drive", G, TIMEOUT_S, [T0 / 1e9])


def _state(r):
    r.end(10**10)
    return ([v.to_json() for v in r.ctx.violations], sorted(r.commands.items()), list(r.ctx.recent),
            r.requests._base, r.replies._base)


def _generated_path(items):
    r = _link()
    for i in range(0, len(items), 2):   # two at a time: below where columns take over
        r.feed_batch(items[i:i + 2])
    return _state(r)


@given(pieces())
def test_columns_judge_a_link_as_the_exact_path_does(items):
    cols = _link()
    cols.feed_columns(PieceColumns.from_tuples(items))
    exact = _link()
    exact.fast = False
    exact.feed_batch(items)
    assert _state(cols) == _state(exact)
    assert _generated_path(items) == _state(exact)


def _late_is_in_time(monkeypatch):
    real = fast_exchange.BulkExchanges.__init__

    def init(self, *a):
        real(self, *a)
        self._surely_ns = 10**18
    monkeypatch.setattr(fast_exchange.BulkExchanges, "__init__", init)


def _any_flag_is_clean(monkeypatch):
    monkeypatch.setattr(fast_exchange.BulkExchanges, "_flag_row",
                        lambda self, i: __import__("numpy").ones(256, bool))


@st.composite
def answered(draw):
    """Every request answered: by our board, or with a bare FLAG; now, or late."""
    out, t = [], T0
    for _ in range(draw(st.integers(1, 20))):
        q, a = draw(st.sampled_from(PAIRS))
        if draw(st.booleans()):
            a = frame_ascii_reply_fast(draw(st.integers(0x30, 0x36)))
        out.append((t, False, q))
        t += draw(st.sampled_from([1_000_000, int(TIMEOUT_S * 1e9) + 1_000_000]))
        out.append((t, True, a))
        t += 1_000_000
    return out


@pytest.mark.parametrize("fault", [_late_is_in_time, _any_flag_is_clean])
def test_a_fault_in_the_columns_path_is_caught(monkeypatch, fault):
    fault(monkeypatch)

    @settings(max_examples=400, derandomize=True, database=None, phases=[Phase.generate])
    @given(answered())
    def same(items):
        cols = _link()
        cols.feed_columns(PieceColumns.from_tuples(items))
        exact = _link()
        exact.fast = False
        exact.feed_batch(items)
        assert _state(cols) == _state(exact)

    with pytest.raises(AssertionError):
        same()
