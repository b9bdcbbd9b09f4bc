"""The rule ids every checker reports (conformance cases, the fuzz oracle, replay, clientcheck,
the transport), and the structured error that carries one.

A rule is told apart by its id, never by the English of a message. `Rule` is a str enum: its
value is the id written in reports and JSON (`"bad-lrc"`), so it compares equal to that string.
To add a rule: add a member here (one line, with what it means), then use it.
"""
from __future__ import annotations

from enum import Enum


class Rule(str, Enum):
    # --- a frame or message, as the grammar reads it --------------------------------------------
    BAD_LRC = "bad-lrc"                      # the LRC does not match
    MALFORMED = "malformed"                  # not a frame of the grammar: syntax, shape, markers
    FIELD_SYNTAX = "field-syntax"            # a field is not written as its type says (-> 0x31)
    UNKNOWN_COMMAND = "unknown-command"      # a command the grammar (revision, profile) lacks
    OUT_OF_RANGE = "out-of-range"            # a value outside its declared range (-> 0x32)
    CONSTRAINT = "constraint"                # a rule across fields is broken (CZ10 -> 0x32)
    BAD_LENGTH = "bad-length"                # NUM or LEN disagrees with what the frame holds
    WRONG_SHAPE = "wrong-shape"              # an answer not of the shape its command declares
    # --- a byte stream, as the framers cut it ---------------------------------------------------
    STRAY_BYTES = "stray-bytes"              # bytes outside any frame
    PARTIAL_DROPPED = "partial-dropped"      # a partial frame dropped after the inter-byte timeout
    INCOMPLETE = "incomplete"                # a frame the stream ended inside
    OVERLONG = "overlong"                    # no end marker within the longest frame
    RESTARTED = "restarted"                  # a new STX inside a frame: the partial one dropped
    # --- an exchange: a request and what came back ----------------------------------------------
    NO_ANSWER = "no-answer"                  # nothing (or not all) came back in time
    LATE_ANSWER = "late-answer"              # the first byte came after the response timeout
    ANSWER_IN_PIECES = "answer-in-pieces"    # a gap inside one answer beyond the inter-byte limit
    WRONG_ANSWER = "wrong-answer"            # a clean frame, but not the answer the request must get
    BAD_ANSWER = "bad-answer"                # the right kind of answer, but its frame is wrong
    MALFORMED_ANSWER = "malformed-answer"    # what came back makes no frame
    EXTRA_ANSWER = "extra-answer"            # more came back than the requests asked for
    UNANSWERED = "unanswered"                # replay: a request with no answer before the next
    UNSOLICITED_ANSWER = "unsolicited-answer"  # an answer with no request waiting for it
    UNEXPECTED_ANSWER = "unexpected-answer"  # an answer where the grammar says silence
    CONNECTION_CLOSED = "connection-closed"  # the peer closed the connection
    TARGET_STOPPED = "target-stopped"        # after an input the target answers nobody: a crash
    STATE = "state"                          # what a setter set does not read back
    BABBLING = "babbling"                    # the target sends without being asked
    # --- a client's use of the protocol (clientcheck) -------------------------------------------
    FRAMING = "framing"                      # bytes of the client that make no frame
    GRAMMAR = "grammar"                      # a client frame the grammar rejects
    ONE_REQUEST_AT_A_TIME = "one-request-at-a-time"
    VELOCITY_BEFORE_MODE = "velocity-before-mode"
    PW_WITHOUT_PF = "pw-without-pf"
    # rules of use with what the client probably meant (conformance/client_rules.py, §8)
    SERVO_ON_COMMAND = "servo-off-command-while-servo-on"  # CX / XD with the servo on (refused)
    MASK_ENCODING = "mask-encoding"          # a PO / PE mask in the encoding the profile does not parse
    REPLY_LEFT_UNREAD = "reply-left-unread"  # a request sent with bytes of the last answer unread
    CLIENT_EXIT = "client-exit"              # the client program exited non-zero
    NO_FRAME = "no-frame"                    # the client program sent nothing
    CLIENT_TIMEOUT = "client-timeout"        # the client program outran --timeout

    def __str__(self):          # the id, as reports print it (not "Rule.BAD_LRC")
        return self.value

    def __format__(self, spec):
        return format(self.value, spec)


class Error(str):
    """One thing wrong, with where: `rule`, the byte `offset` in the frame (or None), the
    `field` it concerns (or None) and `text` for people. It *is* its text (a str), so a
    message that joins errors reads as before; code looks at `.rule`. A timing error also
    carries `measured`: (seconds measured, seconds the profile allows), so whoever holds the
    evidence can ask whether a stall of its own host explains it (transport/stall.py)."""
    __slots__ = ("rule", "offset", "field", "measured")

    def __new__(cls, rule: Rule, offset: int | None, field: str | None, text: str,
                measured: tuple | None = None):
        self = super().__new__(cls, text)
        self.rule = rule
        self.offset = offset
        self.field = field
        self.measured = measured
        return self

    @property
    def text(self) -> str:
        return str.__str__(self)

    def __reduce__(self):       # picklable (Dask ships decodes between workers)
        return (Error, (self.rule, self.offset, self.field, self.text, self.measured))

    def to_json(self) -> dict:
        return {"rule": self.rule.value, "offset": self.offset, "field": self.field, "text": self.text}


def rules_of(errors) -> set:
    """The rules of some errors (plain strings count as MALFORMED)."""
    return {getattr(e, "rule", Rule.MALFORMED) for e in errors}


def first_rule(errors, order, default: Rule) -> Rule:
    """The first rule of `order` any of `errors` carries, else `default`."""
    have = rules_of(errors)
    return next((r for r in order if r in have), default)
