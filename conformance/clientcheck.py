"""Checking a client: watch what a host program sends a reference board and name every frame
that the grammar rejects or that breaks the protocol's rules of use.

Rules (each a MUST): the frame decodes (LRC, field syntax, ranges, a command the profile has);
no velocity command before velocity mode (§5: the robot would silently not move); every PW is
followed by PF before the end (§4: the vendor host always sends PF); no request before the
previous answer arrived (§1: one request, one response).
"""
from __future__ import annotations

import json
from dataclasses import dataclass

from tetra_conformance.spec import FramingError, StreamDecoder
from tetra_conformance.spec.procedures import SETUP
from tetra_conformance.spec.rules import Rule, first_rule
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage

from .client_rules import UseRules


# Each rule's level and the one-line fix an integrator reads beside the frame.
RULE_HELP = {
    Rule.MALFORMED: ("MUST", "frame every request as STX, command, fields, ETX, LRC and write each "
                             "field as its type says (`tetra-conform spec CMD`)"),
    Rule.STRAY_BYTES: ("MUST", "send nothing between frames"),
    Rule.BAD_LRC: ("MUST", "send the XOR of the bytes after STX up to ETX as the LRC (§2.1)"),
    Rule.OUT_OF_RANGE: ("MUST", "keep every value in its declared range (`tetra-conform spec CMD`)"),
    Rule.UNKNOWN_COMMAND: ("MUST", "send only commands this profile has (`tetra-conform spec`)"),
    Rule.ONE_REQUEST_AT_A_TIME: ("MUST", "wait for the answer (or the response timeout) before the next request"),
    Rule.VELOCITY_BEFORE_MODE: ("MUST", "send CZ11 before BE or BV"),
    Rule.PW_WITHOUT_PF: ("MUST", "send PF after the last PW"),
    Rule.CLIENT_EXIT: ("MUST", "the client must exit 0: a crash at start is not a pass"),
    Rule.NO_FRAME: ("MUST", "the client sent nothing: check it opens the port it was given ({port})"),
    Rule.CLIENT_TIMEOUT: ("MUST", "the client must finish within --timeout"),
    # the rules of use (client_rules.py)
    "servo-off-command-while-servo-on": ("MUST", "send DB00 (servo off) before CX or XD"),
    "mask-encoding": ("MUST", "write the mask as this profile parses it (`tetra-conform spec PO`)"),
    "reply-left-unread": ("MUST", "read the whole answer before sending the next request"),
}


def frame_rule(d) -> Rule:
    """The rule of a frame the grammar rejects, named as replay names it for the same bytes."""
    if not getattr(d, "lrc_ok", True):
        return Rule.BAD_LRC
    named = (Rule.UNKNOWN_COMMAND, Rule.OUT_OF_RANGE) if getattr(d, "syntax_ok", True) else (Rule.UNKNOWN_COMMAND,)
    return first_rule(d.errors, named, Rule.MALFORMED)


def rule_help(rule):
    return RULE_HELP.get(rule, ("MUST", ""))


@dataclass
class Violation:
    time: float
    rule: Rule
    frame: str
    detail: str
    level: str = "MUST"

    @property
    def fix(self):
        return rule_help(self.rule)[1]

    def to_json(self):
        return {"rule": self.rule, "level": self.level, "t": round(self.time, 6),
                "frame": self.frame, "detail": self.detail, "fix": self.fix}


class ClientChecker:
    def __init__(self, board, grammar, unread_probe=None):
        self.board = board
        self.grammar = grammar
        # rules of use (conformance/client_rules.py); the transport may hand in an unread probe
        self.rules = UseRules(board, grammar, unread_probe)
        self.dec = StreamDecoder("request")
        self.enabled = {c.code for c in grammar.enabled(board)}
        self.violations: list[Violation] = []
        self.frames = 0
        self.outstanding = None
        self.velocity_mode = False
        self.pending_pw = None
        self.t0 = None

    def observe(self, t, direction, data, peer=None):
        self.t0 = t if self.t0 is None else self.t0
        if direction == "tx":
            self.outstanding = None
            return
        for ev in self.dec.feed(data, t):
            if isinstance(ev, FramingError):  # the rule ids replay gives the same bytes
                self._add(t, Rule.STRAY_BYTES if ev.rule is Rule.STRAY_BYTES else Rule.MALFORMED,
                          ev.raw, ev.reason)
                continue
            self.frames += 1
            self._frame(t, ev.raw)

    def _frame(self, t, raw):
        if self.outstanding is not None:
            self._add(t, Rule.ONE_REQUEST_AT_A_TIME, raw,
                      f"sent before the answer to {self.outstanding} arrived (§1)")
        d = self.grammar.decode(raw, self.board)
        self.outstanding = d.command or "?"
        found = self.rules.request(t, raw, d)
        for f in found:
            self._add(t, f.rule.id, raw, f.detail, f.rule.level)
        if any(f.explains for f in found):
            return  # the rule said why the grammar rejects it: one report per frame
        if d.errors:
            self._add(t, frame_rule(d), raw, "; ".join(d.errors))
            return
        if d.command not in self.enabled:
            self._add(t, Rule.UNKNOWN_COMMAND, raw, f"{d.command} is not a command of this profile")
            return
        mode_code, mode_values = SETUP["velocity_mode"]
        if d.command == mode_code:
            self.velocity_mode = d.values == mode_values
        elif "velocity_mode" in self.grammar.lookup(d.command, self.board).requires \
                and not self.velocity_mode and any(d.values):
            self._add(t, Rule.VELOCITY_BEFORE_MODE, raw,
                      f"{d.command} before CZ11: the board is in position mode and will not move (§5)")
        elif d.command == "PW":
            self.pending_pw = (t, raw)
        elif d.command == "PF":
            self.pending_pw = None

    def _add(self, t, rule, raw, detail, level="MUST"):
        self.violations.append(Violation(t - (self.t0 or t), rule, raw.hex(" "), detail, level))

    def finish(self, report_path=None, client=None):
        """client: what became of the client program ({"exit": code, "timed_out": bool}), for
        the report; its failures are the caller's (`client_failures`)."""
        if self.pending_pw is not None:
            t, raw = self.pending_pw
            self._add(t, Rule.PW_WITHOUT_PF, raw, "PW was never followed by PF: lost at power off (§4)")
            self.pending_pw = None
        if report_path:
            with open(report_path, "w") as fh:
                json.dump(self.to_json(client), fh, indent=1)

    def to_json(self, client=None):
        out = {"board": self.board, "frames": self.frames,
               "violations": [v.to_json() for v in self.violations],
               "not_checked": self.notes()}
        if client is not None:
            out["client"] = client
            out["client_failures"] = [{"rule": r, "level": rule_help(r)[0], "detail": d,
                                       "fix": rule_help(r)[1]} for r, d in client_failures(self, client)]
        return out

    def notes(self) -> list[str]:
        """What this run could not check (say it, do not pass it silently)."""
        return self.rules.notes()

    def failed(self):
        return bool(self.violations)


def client_failures(checker, client) -> list[tuple[str, str]]:
    """(rule, detail) for what the client program itself did wrong: a CI job that runs its
    client here must not go green when the client died, hung or never spoke."""
    out = []
    if client.get("timed_out"):
        out.append((Rule.CLIENT_TIMEOUT, f"the client ran longer than {client['timeout']:g} s and was stopped"))
    elif client.get("exit") not in (0, None):
        out.append((Rule.CLIENT_EXIT, f"the client exited {client['exit']}"))
    if checker.frames == 0:
        out.append((Rule.NO_FRAME, "the client sent no frame"))
    return out


class TcpClientChecker(ClientChecker):
    """The same for the TCP module: every request decodes (markers, LEN, MOD, fields)."""

    def __init__(self, grammar):
        self.board = "tcp"
        self.grammar = grammar
        self.violations = []
        self.frames = 0
        self.pending_pw = None
        self.t0 = None
        self.bufs = {}

    def notes(self):
        return []  # the serial rules of use do not apply to the TCP module

    def observe(self, t, direction, data, peer=None):
        self.t0 = t if self.t0 is None else self.t0
        if direction == "tx":
            return
        framer = self.bufs.setdefault(peer, TcpFramer("request", max_len=1 << 20))
        for m in framer.feed(data):
            if not isinstance(m, TcpMessage):
                continue
            msg = m.raw
            self.frames += 1
            d = self.grammar.decode(msg)
            if d.errors or d.kind != "request":
                self._add(t, frame_rule(d) if d.errors else Rule.MALFORMED, msg,
                          "; ".join(d.errors) or "not a request")
