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
from tetra_conformance.spec.rules import Rule
from tetra_conformance.spec.tcp_stream import TcpFramer, TcpMessage

from .client_rules import UseRules


@dataclass
class Violation:
    time: float
    rule: Rule
    frame: str
    detail: str
    level: str = "MUST"

    def to_json(self):
        return {"time": round(self.time, 6), "rule": self.rule, "frame": self.frame,
                "detail": self.detail, "level": self.level}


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
            if isinstance(ev, FramingError):
                self._add(t, Rule.FRAMING, ev.raw, ev.reason)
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
            self._add(t, Rule.GRAMMAR, raw, "; ".join(d.errors))
            return
        if d.command not in self.enabled:
            self._add(t, Rule.GRAMMAR, raw, f"{d.command} is not a command of this profile")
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

    def finish(self, report_path=None):
        if self.pending_pw is not None:
            t, raw = self.pending_pw
            self._add(t, Rule.PW_WITHOUT_PF, raw, "PW was never followed by PF: lost at power off (§4)")
            self.pending_pw = None
        if report_path:
            with open(report_path, "w") as fh:
                json.dump({"board": self.board, "frames": self.frames,
                           "violations": [v.to_json() for v in self.violations],
                           "not_checked": self.notes()}, fh, indent=1)

    def notes(self) -> list[str]:
        """What this run could not check (say it, do not pass it silently)."""
        return self.rules.notes()

    def failed(self):
        return bool(self.violations)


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
                self._add(t, Rule.GRAMMAR, msg, "; ".join(d.errors) or "not a request")
