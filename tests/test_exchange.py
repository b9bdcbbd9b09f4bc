"""spec.exchange is the one judge: what a request must get, whether it got it, with rule ids;
spec.tcp_stream the one TCP framer. Each verdict shown failing on a seeded wrong answer."""
from __future__ import annotations

from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.spec.exchange import (REFUSED_ANSWER, SYNTAX_ANSWER, Timing, expected_answer,
                                             judge, judge_for)
from tetra_conformance.spec.framing import frame_ascii_reply_fast, frame_request_fast
from tetra_conformance.spec.rules import Error, Rule
from tetra_conformance.spec.stream import split_frames
from tetra_conformance.spec.tcp_module import KILL_TEXT, NAK, tcp_grammar
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage, TcpOverflow

G = serial_grammar()
CG = G.encode_request("CG", (), "drive")
OK = G.encode_reply(G.lookup("CG", "drive"))


def test_what_each_request_must_get():
    bad_lrc = CG[:-1] + bytes([CG[-1] ^ 1])
    assert expected_answer(CG, board="drive").what == "ok"
    assert expected_answer(bad_lrc, board="drive").flag == 0x31   # the profile's bad_lrc
    assert expected_answer(frame_request_fast(b"ZZ"), board="drive").flag == 0x31
    assert expected_answer(frame_request_fast(b"BE1x;0"), board="drive").flag == SYNTAX_ANSWER
    assert expected_answer(G.encode_request("BE", (9999, 0), "drive"), board="drive").flag == REFUSED_ANSWER
    partial = split_frames(CG[:3], "request", inter_byte_timeout=0.05)
    assert expected_answer(partial[0], board="drive").what in ("silence", "flag")
    assert expected_answer(G.encode_request("BE", (0, 0), "drive"), board="drive").also == (REFUSED_ANSWER,)


def test_the_verdict_names_the_rule_not_a_sentence():
    assert judge(CG, OK, Timing(0.001), board="drive").ok
    cases = {
        Rule.WRONG_ANSWER: (CG, frame_ascii_reply_fast(0x31), None),
        Rule.BAD_LRC: (CG, OK[:-1] + b"\x00", None),
        Rule.LATE_ANSWER: (CG, OK, Timing(0.5)),
        Rule.ANSWER_IN_PIECES: (CG, OK, Timing(0.001, 0.2)),
        Rule.EXTRA_ANSWER: (CG, OK + OK, None),
        Rule.STRAY_BYTES: (CG, b"\xff" + OK, None),
        Rule.NO_ANSWER: (CG, b"", None),
    }
    for rule, (req, answer, timing) in cases.items():
        v = judge(req, answer, timing, board="drive")
        assert rule in v.rules, (rule, v.errors)
        assert all(isinstance(e, Error) for e in v.errors)


def test_decode_errors_carry_rule_offset_and_field():
    d = G.decode(CG[:-1] + b"\x00", "drive")
    e = d.errors[0]
    assert (e.rule, e.offset, e.field) == (Rule.BAD_LRC, len(CG) - 1, "lrc")
    d = G.decode(G.encode_request("BE", (9999, 0), "drive"), "drive")
    assert d.errors[0].rule is Rule.OUT_OF_RANGE and d.errors[0].field == "left"


def test_the_tcp_framer_cuts_at_markers_and_words_at_the_head_only():
    t = tcp_grammar()
    maplist = b"DS,3,MAPLIST,NAKED,XX"
    f = TcpFramer("response")
    got = f.feed(NAK + maplist + KILL_TEXT.encode() + b"N")
    assert [m.raw for m in got] == [NAK, maplist, KILL_TEXT.strip().encode()]
    assert f.pending == b"N"   # could still become NAK
    req = TcpFramer("request", max_len=16)
    assert isinstance(req.feed(b"DS,2,1,STATUS" + b"x" * 20)[-1], TcpOverflow)
    j = judge_for("tcp", profile=default_profile())
    assert j.judge(t.encode_request("STATUS"), t.encode_response("STATUS", (1, 0, 0, 2, 0))).ok
    assert Rule.WRONG_ANSWER in j.judge(t.encode_request("STATUS"), NAK).rules
    assert j.judge(b"XS,2,1,STATUS,XX", NAK).ok
