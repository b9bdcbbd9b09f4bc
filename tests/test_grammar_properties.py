"""Property tests over the whole grammar: every command, drawn from its own declaration."""
import io

import construct as c
from hypothesis import assume, given, strategies as st

from tetra_conformance.spec import Decoded, FramingError, StreamDecoder, serial_grammar
from tetra_conformance.spec.command import AsciiReply, BinaryReply, BVReply
from tetra_conformance.spec.exchange import SerialJudge
from tetra_conformance.spec.fields import PayloadError
from tetra_conformance.spec.framing import lrc, fixed_ascii_reply_frame, AsciiReplyFrame, BinaryReplyFrame, BVReplyFrame, BVRequestFrame, RequestFrame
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


def _construct_request(cmd, raw):
    """What construct reads from a request frame: the values, or None (syntax or LRC)."""
    try:
        if cmd.binary_request:
            parsed = BVRequestFrame.parse(raw).body.value
            return (parsed.left, parsed.right)
        frame = RequestFrame.parse(raw)  # Checksum verifies the LRC
    except c.ConstructError:
        return None
    try:
        return tuple(cmd.request.parse(frame.body[len(cmd.code):]).values())
    except PayloadError:
        return None


@given(requests())
def test_construct_and_generated_code_agree_on_valid_frames(ex):
    """The generated decoder (spec/compiled.py) reads every valid request itself, as construct does."""
    cmd = ex.command
    mine = G.generated.generated(ex.raw, cmd.board)
    assert mine is not None, "the generated decoder handed a valid frame to the interpreter"
    assert mine.values == _construct_request(cmd, ex.raw) == ex.values
    assert mine == G._decode(ex.raw, cmd.board)
    if not cmd.binary_request:
        payload = ex.raw[1 + len(cmd.code):-2]
        assert list(cmd.request.parse(payload).values()) == cmd.request.parse_fast(payload)


# bytes a decimal field may almost hold, so the checks of syntax and range are what decides
_JUNK = st.one_of(st.binary(min_size=0, max_size=6),
                  st.text(alphabet="0123456789-;+ _", max_size=6).map(str.encode))


@given(requests(), _JUNK, st.integers(0, 12), st.booleans())
def test_construct_and_generated_code_agree_on_mangled_frames(ex, junk, at, keep_lrc):
    """Bytes put into a valid request, with its LRC made right again (or not): the generated
    decoder returns a verdict exactly when construct reads the frame and the grammar finds
    nothing wrong, and then the interpreter's; otherwise the interpreter's errors stand."""
    cmd = ex.command
    code_end = 1 + len(cmd.code)
    body = ex.raw[code_end:-2]
    at = min(at, len(body))
    bad_body = ex.raw[1:code_end] + body[:at] + junk + body[at:]
    bad = b"\x02" + bad_body + bytes((3, (lrc(bad_body) ^ 3) if keep_lrc else ex.raw[-1]))
    slow = _construct_request(cmd, bad)
    reference = G._decode(bad, cmd.board)
    mine = G.generated.generated(bad, cmd.board)
    if mine is None:
        assert reference.errors or reference.command != cmd.code
    else:
        assert mine == reference and not reference.errors
        if reference.command == cmd.code:
            assert mine.values == slow
    assert G.decode_uncached(bad, cmd.board) == reference  # the hot path: one verdict
    if slow is None and reference.command == cmd.code:
        assert mine is None and reference.errors
    if not cmd.binary_request:  # the interpreter's own fast path agrees with construct too
        try:
            fast = tuple(cmd.request.parse_fast(bad_body[len(cmd.code):]))
        except PayloadError:
            fast = None
        try:
            construct = tuple(cmd.request.parse(bad_body[len(cmd.code):]).values())
        except PayloadError:
            construct = None
        assert fast == construct


@given(st.one_of(requests(), replies()), st.data())
def test_generated_and_interpreted_verdicts_agree_on_any_changed_frame(ex, data):
    """Any one byte changed, dropped or added, decoded for any board and answer-to: the hot
    path's verdict is the interpreter's (the same errors, at the same bytes)."""
    raw = ex.raw
    i = data.draw(st.integers(0, len(raw) - 1), label="index")
    b = data.draw(st.integers(0, 255), label="byte")
    bad = data.draw(st.sampled_from([raw, raw[:i] + bytes([b]) + raw[i + 1:], raw[:i] + raw[i + 1:],
                                     raw[:i] + bytes([b]) + raw[i:]]), label="frame")
    board = data.draw(st.sampled_from([None, ex.command.board, "power", "drive"]), label="board")
    answer_to = data.draw(st.sampled_from([None, ex.command.code, "BV", "XX"]), label="answer_to")
    outcome = []
    for decode in (G._decode, G.decode_uncached):
        try:
            outcome.append(decode(bad, board, answer_to))
        except Exception as exc:  # noqa: BLE001  (the same exception from both, or a failure)
            outcome.append((type(exc), str(exc)))
    assert outcome[0] == outcome[1]
    if isinstance(outcome[0], Decoded) and not outcome[0].errors:
        assert G.generated.generated(bad, board, answer_to) == outcome[0]


_judges = {b: SerialJudge(G, b, G.profile) for b in ("power", "drive")}


def _clean_request_agrees(raw, board):
    """clean_request (replay's judge of a request) says a command exactly where the generated
    decoder reads raw as that board's request, and nothing where it does not."""
    if len(raw) < 2 or raw[1] < 0x41 or board is None:
        return
    mine = G.generated.generated(raw, board)
    code = G.generated.clean_request(raw, board)
    assert code == (None if mine is None else mine.command), raw
    if (board, code) in G.generated.text_only_requests:  # replay then skips the cut's regex
        assert [e.raw for e in StreamDecoder("request", max_frame_len=len(raw)).feed(raw)] == [raw]


@given(st.one_of(requests(), replies()), st.data())
def test_clean_request_is_the_generated_verdict_on_any_changed_frame(ex, data):
    raw = ex.raw
    i = data.draw(st.integers(0, len(raw) - 1), label="index")
    b = data.draw(st.integers(0, 255), label="byte")
    bad = data.draw(st.sampled_from([raw, raw[:i] + bytes([b]) + raw[i + 1:], raw[:i] + raw[i + 1:],
                                     raw[:i] + bytes([b]) + raw[i:]]), label="frame")
    for board in ("power", "drive"):
        _clean_request_agrees(bad, board)


@given(replies(), st.data())
def test_clean_answer_is_the_generated_verdict_on_any_changed_answer(ex, data):
    """clean_answer (replay's judge of an answer) is True exactly where the generated decoder
    reads the bytes as that command's success answer (what the exchange judge calls success)."""
    raw = ex.raw
    i = data.draw(st.integers(0, len(raw) - 1), label="index")
    b = data.draw(st.integers(0, 255), label="byte")
    bad = data.draw(st.sampled_from([raw, raw[:i] + bytes([b]) + raw[i + 1:], raw[:i] + raw[i + 1:],
                                     raw[:i] + bytes([b]) + raw[i:]]), label="frame")
    body = bad[1:-2]
    fixed = bad[:1] + body + bytes((3, lrc(body) ^ 3 if bad[1:2] >= b"\x30" else lrc(body[2:]) ^ 3))
    for frame in (bad, fixed):
        for board in ("power", "drive"):
            for answer_to in {ex.command.code, "BV", "AA", "XX"}:
                if answer_to not in G.commands[board]:
                    continue   # replay asks only about a command of the link's board
                mine = G.generated.generated(frame, board, answer_to)
                success = mine is not None and _judges[board].is_success(answer_to, mine)
                assert G.generated.clean_answer(frame, board, answer_to) == success, \
                    (frame, board, answer_to)


@given(requests(), _JUNK, st.integers(0, 12))
def test_clean_request_is_the_generated_verdict_on_mangled_frames(ex, junk, at):
    body = ex.raw[1:-2]
    at = min(at + 1 + len(ex.command.code), len(body))
    bad_body = body[:at] + junk + body[at:]
    _clean_request_agrees(b"\x02" + bad_body + bytes((3, lrc(bad_body) ^ 3)), ex.command.board)


@given(replies())
def test_generated_code_reads_every_valid_reply(ex):
    mine = G.generated.generated(ex.raw, ex.command.board, ex.command.code)
    assert mine is not None, "the generated decoder handed a valid reply to the interpreter"
    assert mine == G._decode(ex.raw, ex.command.board, ex.command.code)


@given(st.one_of(requests(), replies()))
def test_generated_encoders_build_what_construct_builds(ex):
    cmd = ex.command
    if ex.raw[1:2].isalpha():
        assert G.encode_request(cmd.code, list(ex.values), cmd.board) == ex.raw
        if not cmd.binary_request:
            assert RequestFrame.build({"body": ex.raw[1:-2]}) == ex.raw
    elif isinstance(cmd.reply, AsciiReply):
        payload = cmd.reply.payload.construct.build(dict(zip(cmd.reply.payload.names, ex.values)))
        assert G.encode_reply(cmd, list(ex.values)) == G.encode_reply(cmd, dict(
            zip(cmd.reply.payload.names, ex.values))) == bytes((2, cmd.reply.ok)) + payload + \
            bytes((3, lrc(payload) ^ cmd.reply.ok ^ 3))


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


# A reply whose payload holds 0x03 (BV's binary bytes, the fixed-position PB/CS/CP answers) or
# 0x02 (a binary word's byte, read without context as a new STX) can only be cut right with the
# request's context (StreamDecoder.expect); without it, the decoder reads what has arrived, so
# how the bytes were chunked decides. Those are left out here and covered with their context by
# the replay and fuzz oracles.
_CONTEXT_FREE = replies().filter(lambda e: not {2, 3} & set(e.raw[1:-2]))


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


_TOKENS = [b"+5", b" 5", b"5 ", b"5_0", b"", b"-", b"--5", b"0x5", b"5.0", "\u0663".encode(), b"\xd9\xa3",
           b"99999999999", b"-0", b"007", b";", b"5;", b"-99999"]


def test_generated_code_and_interpreter_agree_on_tricky_field_text():
    """Every command, its first field's text replaced by what int() would take but the grammar
    must not (a sign, spaces, underscores, other digits), and by edge values: one verdict."""
    checked = 0
    for cmd in G._by_code.values():
        if cmd.binary_request or not cmd.request.fields:
            continue
        values = [f.lo if f.lo is not None else 1 for f in cmd.request.fields]
        try:
            good = G.encode_request(cmd.code, [int(v) for v in values], cmd.board)
        except Exception:  # noqa: BLE001  (a field whose range is a profile table)
            continue
        payload = good[1 + len(cmd.code):-2]
        first = cmd.request.fields[0]
        cut = first.width if first.width else (payload.find(b";") if b";" in payload else len(payload))
        for token in _TOKENS:
            body = cmd.code.encode() + token + payload[cut:]
            raw = b"\x02" + body + bytes((3, lrc(body) ^ 3))
            reference = G._decode(raw, cmd.board)
            assert G.decode_uncached(raw, cmd.board) == reference, (cmd, token)
            mine = G.generated.generated(raw, cmd.board)
            assert (mine is None) == bool(reference.errors), (cmd, token, reference.errors)
            checked += 1
    assert checked > 100


_TEXT10 = [b"12", b"-12", b"+12", b"1 2", b"", b"-", b"1.5", b"-1.5", b".5", b"-.5", b"1.", b"1.55",
           b"1_0", b"\xd9\xa3", b"0x5", b"1e3", b"12.5 ", b" nan", b"1.-5", b"--1.5", b"9999999999"]


def test_generated_code_and_interpreter_agree_on_padded_text():
    """AC0/AC1's 10-character numbers (read inline by the generated code, anything unusual
    handed to the field's decode_bytes): every odd text, one verdict with the interpreter."""
    checked = 0
    for code in ("AC0", "AC1"):
        cmd = G.commands["drive"][code]
        for token in _TEXT10:
            for right_pad in (False, True):
                text = (token.ljust(10) if right_pad else token.rjust(10))[:10]
                payload = text * len(cmd.reply.payload.fields)
                body = bytes((cmd.reply.ok,)) + payload
                raw = b"\x02" + body + bytes((3, lrc(body) ^ 3))
                reference = G._decode(raw, "drive", code)
                mine = G.generated.generated(raw, "drive", code)
                assert (mine is None) == bool(reference.errors), (code, text, reference.errors)
                assert mine is None or mine == reference, (code, text)
                checked += 1
    assert checked == 2 * 2 * len(_TEXT10)
