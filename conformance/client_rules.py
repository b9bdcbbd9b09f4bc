"""Rules of use for clientcheck: the client mistakes the vendor host and field clients make
(PROTOCOL.md §8), each with an id, a level and a sentence saying what the client probably meant.

These are not grammar verdicts (spec/ decides whether bytes are valid); they read a request the
grammar already decoded, with what the client sent before, and say why it will not do what the
client wanted. A finding may explain a frame the grammar rejects (a mask sent as one byte, an
unknown command): then it `explains` it and clientcheck reports it once, under this rule.

Sans-I/O. Whether a reply was left unread, or a request sent before its answer came, is not
read from the frames but from what the link showed: conformance/link_evidence.py.
"""
from __future__ import annotations

from dataclasses import dataclass

from tetra_conformance.spec.fields import Digit, OffsetByte
from tetra_conformance.spec.rules import Rule


@dataclass(frozen=True)
class UseRule:
    id: Rule
    level: str     # MUST: the board will refuse or mis-read it; SHOULD: it works, but badly
    title: str
    section: str


SERVO_ON = UseRule(Rule.SERVO_ON_COMMAND, "MUST",
                   "a command that needs the servo off (CX, XD) sent while the servo is on", "§5, §8")
MASK_BYTE = UseRule(Rule.MASK_ENCODING, "MUST",
                    "a PO / PE mask in the other encoding than the profile parses", "§8")
UNKNOWN = UseRule(Rule.UNKNOWN_COMMAND, "MUST", "a command this board does not answer", "§3, §8")
RULES = (SERVO_ON, MASK_BYTE, UNKNOWN)


@dataclass(frozen=True)
class Finding:
    rule: UseRule
    detail: str
    explains: bool = False  # it accounts for the grammar's rejection of the same frame


class UseRules:
    """Feed every request the client sent (`request(t, raw, decoded)`), in order."""

    def __init__(self, board: str, grammar):
        self.board = board
        self.grammar = grammar
        self.profile = grammar.profile
        self.servo_on_by: str | None = None     # the DB frame that turned the servo on

    def request(self, t: float, raw: bytes, d) -> list[Finding]:
        out = []
        cmd = self.grammar.match_code(raw[1:-2], self.board) if len(raw) > 3 else None
        if cmd is None or not self.grammar.answers(cmd):
            out.append(self._unknown(raw, d, cmd))
        elif d.syntax_ok and not d.errors:
            self._state(d, cmd, out)
        else:
            found = self._mask(cmd, d)
            if found:
                out.append(found)
        return out

    # --- the rules ------------------------------------------------------------------------------

    def _state(self, d, cmd, out):
        if d.command == "DB":
            self.servo_on_by = d.raw.decode("latin-1")[1:-2] if any(d.values) else None
        elif "servo_off" in cmd.requires and self.servo_on_by:
            effect = {"CX": "the odometry reset silently fails",
                      "XD": "the parameters are not saved"}.get(d.command, "it is not carried out")
            out.append(Finding(SERVO_ON, f"{d.command} sent while the servo is on (after "
                                         f"{self.servo_on_by}): the board refuses it with 0x32 "
                                         f"(§5) and {effect}; send it before DB11 or after DB00"))

    def _mask(self, cmd, d) -> Finding | None:
        """A PO / PE mask in the encoding the profile does not parse (§8)."""
        if not any(v.setting == "power.mask_encoding" for v in cmd.variants):
            return None
        payload = d.payload
        field = cmd.request.fields[0]
        setting = f"power.mask_encoding = {self.profile.setting('power.mask_encoding')}"
        if isinstance(field, OffsetByte):
            if len(payload) > 1 and payload.isdigit():
                return Finding(MASK_BYTE, f"{cmd.code} mask {payload.decode()!r} looks like decimal "
                                          f"digits, but this profile ({self.profile.name}, {setting}) "
                                          f"reads one byte value+'0'", explains=True)
            return None
        if len(payload) == 1 and not payload.isdigit():
            mask = OffsetByte("mask").decode_bytes(payload)
            shown = payload.decode("latin-1") if 0x20 < payload[0] < 0x7F else f"0x{payload[0]:02X}"
            return Finding(MASK_BYTE, f"{cmd.code} mask byte {shown!r} is not a decimal digit: looks "
                                      f"like one byte value+'0' (mask {mask} sent as {shown!r}); "
                                      f"this profile ({self.profile.name}, {setting}) reads decimal "
                                      f"digits: send {cmd.code}{mask}, or check against a profile "
                                      f"with power.mask_encoding = byte (vendor-host)", explains=True)
        return None

    def _unknown(self, raw, d, cmd) -> Finding:
        code = (cmd.code if cmd else raw[1:3].decode("latin-1"))
        payload = raw[1 + len(code):-2]
        if cmd is not None:  # declared, but this profile's board does not answer it
            key, value = cmd.enabled_by or ("power.extensions", True)
            why = (f"{code} is not answered under profile {self.profile.name}: it needs "
                   f"{key} = {value!r} (§8)")
            return Finding(UNKNOWN, why, explains=True)
        where = ""
        other = [b for b in self.grammar.commands if b != self.board and code in self.grammar.commands[b]]
        if other:
            o = self.grammar.commands[other[0]][code]
            where = f" ({code} is a {other[0]} board command: {o.title})"
        best = nearest(code, payload, [c for c in self.grammar.enabled(self.board)])
        hint = f": did you mean {best.code} ({best.title})?" if best else ""
        return Finding(UNKNOWN, f"{code!r} is not a {self.board} board command{where}{hint}",
                       explains=True)


def nearest(code: str, payload: bytes, commands):
    """The known command the client most likely meant: fewest edits to the code, then one whose
    request could carry this payload (CO with twelve bytes is CX, not CG or CZ), then by name."""
    def fits(cmd):
        fields = cmd.request.fields
        if not payload:
            return not fields
        if not fields or cmd.binary_request:
            return False
        fixed = cmd.request.fixed_len
        if fixed is None:  # delimited decimal fields take any length
            return True
        digits_only = all(isinstance(f, Digit) for f in fields)
        return fixed == len(payload) and (payload.isdigit() or not digits_only)

    scored = [(_edits(code, c.code), not fits(c), c.code, c) for c in commands]
    scored = [s for s in scored if s[0] <= max(1, len(code) - 1)]
    return min(scored, key=lambda s: s[:3])[3] if scored else None


def _edits(a: str, b: str) -> int:
    prev = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        cur = [i]
        for j, cb in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ca != cb)))
        prev = cur
    return prev[-1]
