"""Property tests over the whole grammar: every command, drawn from its own declaration."""
import io

import construct as c
from hypothesis import assume, given, strategies as st

from tetra_conformance.spec import FramingError, StreamDecoder, serial_grammar
from tetra_conformance.spec.command import AsciiReply, BinaryReply, BVReply
from tetra_conformance.spec.fields import PayloadError
from tetra_conformance.spec.framing import fixed_ascii_reply_frame, AsciiReplyFrame, BinaryReplyFrame, BVReplyFrame, BVRequestFrame, RequestFrame
from tetra_conformance.spec.strategies import replies, requests

G = serial_grammar()


@given(requests())
def test_request_build_parse_round_trip(ex):
    d = G.decode(ex.raw, ex.command.board)
    assert d.command == ex.command.code
    assert d.values == ex.values
    assert d.lrc_ok and not d.errors


@given(replies())
def test_reply_build_parse_round_trip(ex):
    d = G.decode(ex.raw, ex.command.board, ex.command.code)
    assert not d.errors, d.errors
    assert d.command == ex.command.code
    if isinstance(ex.command.reply, (AsciiReply, BVReply, BinaryReply)):
        assert tuple(d.values) == tuple(ex.values)


@given(requests())
def test_construct_and_fast_path_agree_on_valid_payloads(ex):
    cmd = ex.command
    if cmd.binary_request:
        parsed = BVRequestFrame.parse(ex.raw).body.value
        assert (parsed.left, parsed.right) == ex.values
        return
    frame = RequestFrame.parse(ex.raw)  # Checksum verifies the LRC
    payload = frame.body[len(cmd.code):]
    assert list(cmd.request.parse(payload).values()) == cmd.request.parse_fast(payload)


@given(requests(), st.binary(min_size=0, max_size=6), st.integers(0, 12))
def test_construct_and_fast_path_agree_on_mangled_payloads(ex, junk, at):
    cmd = ex.command
    assume(not cmd.binary_request)
    payload = ex.raw[1 + len(cmd.code):-2]
    at = min(at, len(payload))
    bad = payload[:at] + junk + payload[at:]
    try:
        fast = cmd.request.parse_fast(bad)
    except PayloadError:
        fast = None
    try:
        slow = list(cmd.request.parse(bad).values())
    except PayloadError:
        slow = None
    assert fast == slow


@given(replies())
def test_reply_frames_parse_with_construct(ex):
    shape = ex.command.reply
    if isinstance(shape, BinaryReply):
        BinaryReplyFrame.parse(ex.raw)
    elif isinstance(shape, BVReply):
        BVReplyFrame.parse(ex.raw)
    elif isinstance(shape, AsciiReply) and shape.fixed_len is not None:
        fixed_ascii_reply_frame(shape.fixed_len).parse(ex.raw)
    else:
        AsciiReplyFrame.parse(ex.raw)


@given(st.one_of(requests(), replies()), st.data())
def test_any_single_changed_byte_is_reported(ex, data):
    raw = ex.raw
    i = data.draw(st.integers(0, len(raw) - 1), label="index")
    new = data.draw(st.integers(0, 255).filter(lambda b: b != raw[i]), label="byte")
    bad = raw[:i] + bytes([new]) + raw[i + 1:]
    dec = StreamDecoder("any", max_frame_len=len(bad) + 8)
    events = dec.feed(bad) + dec.flush()
    frames = [e for e in events if not isinstance(e, FramingError)]
    framing_reported = len(frames) != 1 or len(events) != 1
    answer_to = None if bad[1:2].isalpha() else ex.command.code
    assert framing_reported or G.decode(frames[0].raw, ex.command.board, answer_to).errors


# A reply whose payload holds 0x03 (BV's binary bytes, the fixed-position PB/CS/CP answers) can
# only be cut right with the request's context (StreamDecoder.expect); without it, the decoder
# reads what has arrived, so how the bytes were chunked decides. Those are left out here and
# covered with their context by the replay and fuzz oracles.
_CONTEXT_FREE = replies().filter(lambda e: b"\x03" not in e.raw[1:-2])


@given(st.lists(st.one_of(requests(), _CONTEXT_FREE), min_size=1, max_size=8), st.data())
def test_chunking_yields_the_same_frames(examples, data):
    stream = b"".join(e.raw for e in examples)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    dec = StreamDecoder("any")
    got = []
    prev = 0
    for cut in cuts + [len(stream)]:
        got += dec.feed(stream[prev:cut])
        prev = cut
    whole = StreamDecoder("any").feed(stream)
    assert [getattr(e, "raw", None) for e in got] == [getattr(e, "raw", None) for e in whole]


@given(st.lists(requests(), min_size=1, max_size=6))
def test_requests_one_byte_at_a_time_with_garbage_between(examples):
    stream = b"".join(b"\xff\x00" + e.raw for e in examples)
    dec = StreamDecoder("request")
    events = []
    for b in stream:
        events += dec.feed(bytes([b]))
    assert [e.raw for e in events if not isinstance(e, FramingError)] == [e.raw for e in examples]


@given(st.binary(max_size=400))
def test_decoder_never_raises_on_arbitrary_bytes(data):
    for direction in ("request", "reply", "any"):
        dec = StreamDecoder(direction)
        for ev in dec.feed(data) + dec.flush():
            if not isinstance(ev, FramingError):
                G.decode(ev.raw)  # must not raise either: a cut frame always decodes to a verdict


def test_binary_frame_is_cut_by_num_not_by_first_etx():
    frame = G.encode_reply(G.lookup("PI"), [3, 0x0303])
    assert frame.index(b"\x03") < len(frame) - 2
    events = StreamDecoder("reply").feed(frame + frame)
    assert [e.raw for e in events] == [frame, frame]


def test_new_stx_inside_a_frame_restarts_it():
    good = G.encode_request("CG")
    events = StreamDecoder("request").feed(b"\x02PE6" + good)
    assert isinstance(events[0], FramingError) and "new STX" in events[0].reason
    assert events[1].raw == good


def test_inter_byte_timeout_drops_a_partial_frame():
    dec = StreamDecoder("request", inter_byte_timeout=0.05)
    assert dec.feed(b"\x02PE", now=0.0) == []
    events = dec.feed(b"\x02CG\x03\x07", now=1.0)
    assert isinstance(events[0], FramingError) and "timeout" in events[0].reason
    assert events[1].raw == b"\x02CG\x03\x07"


def test_bv_reply_with_etx_in_data_is_cut_at_16_bytes():
    bv = G.lookup("BV")
    reply = G.encode_reply(bv, [3, 0x0303, 3, 0, 0])
    assert b"\x03" in reply[2:14]
    dec = StreamDecoder("reply")
    dec.expect(16)
    assert [e.raw for e in dec.feed(reply)] == [reply]
    assert [e.raw for e in StreamDecoder("reply").feed(reply)] == [reply]  # by its LRC alone
    assert G.decode(reply, "drive", "BV").fields["x"] == 3
