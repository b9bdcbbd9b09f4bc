"""The numpy path (spec/bulk.py) against the exact one: on any bytes it calls a frame clean
exactly where the generated decoders do, and a summary of a stream is the same either way.
A seeded fault in the numpy path makes the comparison fail."""
from collections import Counter

import numpy as np
import pytest
from hypothesis import Phase, given, settings, strategies as st

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar
from tetra_conformance.spec import bulk
from tetra_conformance.spec.framing import lrc
from tetra_conformance.spec.strategies import replies, requests

G = serial_grammar("2024-01-25")
BOARDS = (None, "power", "drive")


REQUESTS = requests()


@st.composite
def mangled(draw):
    """A request with one byte changed, dropped or added, junk in its fields (its LRC made
    right again, or not), or left alone."""
    raw = draw(REQUESTS).raw
    i = draw(st.integers(0, len(raw) - 1))
    b = draw(st.integers(0, 255))
    junk = draw(st.one_of(st.binary(max_size=4),
                          st.text(alphabet="0123456789-;+ _", max_size=25).map(str.encode)))
    body = raw[1:-2]
    at = draw(st.integers(1, max(1, len(body))))
    fixed = body[:at] + junk + body[at:]
    return draw(st.sampled_from([
        raw, raw[:i] + bytes([b]) + raw[i + 1:], raw[:i] + raw[i + 1:], raw[:i] + bytes([b]) + raw[i:],
        b"\x02" + fixed + bytes((3, lrc(fixed) ^ 3)), b"\x02" + fixed + raw[-2:],
        raw[:-1] + bytes([raw[-1] ^ max(1, b)]), draw(wide())]))


DECIMAL = [c for b in ("power", "drive") for c in G.commands[b].values()
           if c.request.fields and all(type(f).__name__ == "Dec" for f in c.request.fields)]


@st.composite
def wide(draw):
    """A decimal request with values from far wider than its ranges (ends included)."""
    cmd = draw(st.sampled_from(DECIMAL))
    values = [draw(st.one_of(st.integers(-10**6, 10**6), st.sampled_from(
        [v for f in cmd.request.fields if f.lo is not None for v in (f.lo - 1, f.lo, f.hi, f.hi + 1)] or [0]),
        st.integers(-10**25, 10**25))) for _ in cmd.request.fields]
    return G.encode_request(cmd.code, values, cmd.board)


FRAMES = st.lists(mangled(), min_size=1, max_size=12)


def _verdicts(checker, pieces, whole=None):
    buf = bulk.Bytes(b"".join(pieces))
    lengths = np.array([len(p) for p in pieces], np.int64)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    codes = checker.codes(buf, starts, lengths, whole=whole)
    out = []
    for raw, c in zip(pieces, codes):
        if c == bulk.ASK:
            got = checker.ask(raw)
            out.append(None if got is None else checker.names[got])
        else:
            out.append(None if c == bulk.NOT_CLEAN else checker.names[c])
    return out


def _reference(raw, board):
    return G.generated.clean_request(raw, board)


@given(FRAMES)
def test_bulk_verdicts_are_the_generated_ones_on_changed_frames(pieces):
    for board in BOARDS:
        assert _verdicts(bulk.RequestChecker(G, board), pieces) == [_reference(p, board) for p in pieces]


@given(st.lists(st.binary(max_size=20), min_size=1, max_size=10))
def test_bulk_verdicts_on_any_pieces(pieces):
    for board in BOARDS:
        assert _verdicts(bulk.RequestChecker(G, board), pieces) == [_reference(p, board) for p in pieces]


# --- a stream's summary, through runs judged at once or frame by frame -------------------------

def _summary(stream, board, chunk, run_bytes=None):
    """What `decode --stream --summary` counts: frames per command, errors per kind, both in
    the order they first come, and the exit code."""
    dec = StreamDecoder("any")
    runs = bulk.RequestRuns(G, board, dec, run_bytes) if run_bytes else None
    per_command, per_error, worst = Counter(), Counter(), 0
    pieces = [stream[i:i + chunk] for i in range(0, len(stream), chunk)] + [b""]
    for piece in pieces:
        if runs is None:
            events = dec.feed(piece) if piece else dec.flush()
        else:
            events = runs.feed(piece) if piece else runs.finish()
        for e in events:
            if isinstance(e, FramingError):
                per_error[(e.reason, e.offset)] += 1
                worst = 1
            elif isinstance(e, bulk.CleanRun):
                for code, n in e.counts:
                    per_command[code] += n
            else:
                d = G.decode(e.raw, board)
                per_command[d.command or d.kind] += 1
                for err in d.errors:
                    per_error[(err, e.offset)] += 1
                    worst = 1
    return list(per_command.items()), list(per_error.items()), worst


@st.composite
def streams(draw):
    parts = draw(st.lists(st.one_of(
        st.builds(lambda ex: ex.raw, REQUESTS),
        mangled(),
        st.builds(lambda ex: ex.raw, replies()),
        st.binary(max_size=6)), max_size=40))
    return b"".join(parts)


def _agree(stream, board, chunk, run_bytes):
    assert _summary(stream, board, chunk, run_bytes) == _summary(stream, board, chunk)


@given(streams(), st.sampled_from(BOARDS), st.integers(1, 300), st.integers(1, 600))
def test_a_summary_is_the_same_through_runs_judged_at_once(stream, board, chunk, run_bytes):
    _agree(stream, board, chunk, run_bytes)


@given(st.binary(max_size=300), st.sampled_from(BOARDS), st.integers(1, 64), st.integers(1, 200))
def test_a_summary_of_any_bytes_is_the_same(stream, board, chunk, run_bytes):
    _agree(stream, board, chunk, run_bytes)


# --- seeded faults: the comparison must catch them --------------------------------------------

def _no_lrc(monkeypatch):
    real = bulk.frame_xor
    monkeypatch.setattr(bulk, "frame_xor", lambda *a: np.full(len(real(*a)), 2, np.uint8))


def _no_ranges(monkeypatch):
    real = bulk._decimal
    monkeypatch.setattr(bulk, "_decimal", lambda buf, ps, pe, ranges: real(buf, ps, pe, (None,) * len(ranges)))


def _one_field_too_many(monkeypatch):
    real = bulk._decimal
    monkeypatch.setattr(bulk, "_decimal", lambda buf, ps, pe, ranges: real(buf, ps, pe, ranges + (None,))
                        if len(ranges) == 1 else real(buf, ps, pe, ranges))


@pytest.mark.parametrize("fault", [_no_lrc, _no_ranges, _one_field_too_many])
def test_a_fault_in_the_numpy_path_is_caught(monkeypatch, fault):
    fault(monkeypatch)

    @settings(max_examples=500, derandomize=True, database=None, phases=[Phase.generate])
    @given(FRAMES)
    def verdicts(pieces):
        for board in BOARDS:
            assert _verdicts(bulk.RequestChecker(G, board), pieces) == [_reference(p, board) for p in pieces]

    with pytest.raises(AssertionError):
        verdicts()


def test_a_run_of_clean_requests_is_one_clean_run():
    stream = b"".join(G.encode_request(c, v, "drive") for c, v in
                      [("BE", [100, -200]), ("AA", []), ("BH", [0, 1500]), ("BE", [-1500, 7])] * 50)
    dec = StreamDecoder("any")
    runs = bulk.RequestRuns(G, "drive", dec, run_bytes=1)
    out = runs.feed(stream) + runs.finish()
    assert out == [bulk.CleanRun([("BE", 100), ("AA", 50), ("BH", 50)], 200, len(stream))]
