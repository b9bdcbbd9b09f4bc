"""The serial grammar: every command of power_board.py and drive_board.py, at a revision and
under a device profile, with decode and encode.

`decode` turns one frame (as spec/stream.py cuts them) into a Decoded; `encode_request` and
`encode_reply` build frames. Both read only the declarations: the boards, the suite, the fuzzer
and capture replay all go through here.
"""
from __future__ import annotations

import dataclasses
import struct
from functools import lru_cache
from typing import Iterable, NamedTuple

from . import drive_board, power_board
from .compiled import generate
from .command import ALL_REVISIONS, MANUAL, AsciiReply, BinaryReply, BVReply, FlagReply, SerialCommand
from .fields import Field, PayloadError
from .framing import (BV_REPLY_LEN, BV_REQUEST_LEN, ETX, FLAG_VALUES, STX, frame_ascii_reply_fast,
                      frame_binary_reply_fast, frame_request_fast, lrc)
from .profile import Profile, default_profile
from .rules import Error, Rule

BOARDS = ("power", "drive")
ALL_COMMANDS: tuple[SerialCommand, ...] = power_board.COMMANDS + drive_board.COMMANDS


class GrammarError(ValueError):
    """Raised for things the grammar cannot do (unknown command, values that do not fit)."""


class Decoded(NamedTuple):
    """One decoded frame. Read-only (decodes are cached and shared); a tuple because the hot
    path (spec/compiled.py) makes one per frame, three times faster than a frozen dataclass."""
    raw: bytes
    kind: str                       # request | ascii | binary | bv
    command: str | None
    board: str | None
    flag: int | None
    values: tuple                   # payload values in wire order (words for a binary frame)
    fields: dict                    # name -> value
    lrc_ok: bool
    errors: tuple                   # human-readable, each says where
    payload: bytes = b""
    syntax_ok: bool = True          # False: the frame could not be read as its command (-> 0x31)

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_json(self) -> dict:
        return {"command": self.command, "board": self.board, "kind": self.kind, "flag": self.flag,
                "values": list(self.values), "fields": dict(self.fields), "lrc_ok": self.lrc_ok,
                "errors": list(self.errors), "hex": self.raw.hex(" "),
                "payload": self.payload.decode("latin-1") if self.kind == "ascii" else None}


def _classify(raw: bytes) -> str:
    """The byte after STX tells the frame shape: a letter starts a command code, 0x30-0x3F is a
    FLAG, anything lower is NUM_H of a binary reply (NUM_H is 0x03 for the 500-word logs)."""
    b1 = raw[1]
    if b1 >= 0x41:
        return "request"
    if 0x30 <= b1 <= 0x3F:
        return "ascii"
    return "binary"


class SerialGrammar:
    def __init__(self, revision: str = MANUAL, profile: Profile | None = None):
        if revision not in ALL_REVISIONS:
            raise GrammarError(f"unknown revision {revision!r}; known: {', '.join(ALL_REVISIONS)}")
        self.revision = revision
        self.profile = profile or default_profile()
        self.commands: dict[str, dict[str, SerialCommand]] = {b: {} for b in BOARDS}
        for cmd in ALL_COMMANDS:
            if revision in cmd.revisions:
                self.commands[cmd.board][cmd.code] = self._resolve(cmd)
        self._by_code = {}
        for b in BOARDS:  # a code on both boards (PE): without a board, the power board's
            for c in self.commands[b].values():
                self._by_code.setdefault(c.code, c)
        # The hot path is generated from these declarations (spec/compiled.py); it hands every
        # frame with anything wrong to _decode, which writes the errors.
        self.generated = generate(self)
        self.decode_uncached = self.generated.decode
        self.decode = lru_cache(maxsize=65536)(self.decode_uncached)

    def _resolve(self, cmd: SerialCommand) -> SerialCommand:
        """The declaration as this profile reads it: each variant whose setting holds replaces
        the declared request or reply (spec/settings.py, PROTOCOL.md §8)."""
        for v in cmd.variants:
            if self.profile.setting(v.setting) == v.value:
                cmd = dataclasses.replace(
                    cmd, request=v.request if v.request is not None else cmd.request,
                    reply=v.reply_for(cmd.reply), constraints=cmd.constraints + v.constraints,
                    notes=f"{cmd.notes}; {v.setting} = {v.value}: {v.notes}".strip("; ") if v.notes
                    else cmd.notes)
        return cmd

    def answers(self, cmd: SerialCommand) -> bool:
        """Whether a device of this profile answers `cmd` (the §4.2 set, drive PE, ...)."""
        if cmd.extension and not self.profile.get(cmd.board, "extensions", False):
            return False
        if cmd.enabled_by and self.profile.setting(cmd.enabled_by[0]) != cmd.enabled_by[1]:
            return False
        return True

    # --- lookups --------------------------------------------------------------------------------

    def enabled(self, board: str) -> list[SerialCommand]:
        """The commands a device of this profile answers."""
        return [c for c in self.commands[board].values() if self.answers(c)]

    def lookup(self, code: str, board: str | None = None) -> SerialCommand:
        cmd = self.commands[board].get(code) if board else self._by_code.get(code)
        if cmd is None:
            where = f" on the {board} board" if board else ""
            raise GrammarError(f"unknown command {code!r}{where} at revision {self.revision}")
        return cmd

    def match_code(self, body: bytes, board: str | None = None) -> SerialCommand | None:
        table = self.commands[board] if board else self._by_code
        for n in (3, 2):
            cmd = table.get(body[:n].decode("latin-1"))
            if cmd is not None:
                return cmd
        return None

    def word_count(self, cmd: SerialCommand) -> int:
        return int(self.profile.board(cmd.board).get("binary_words", {}).get(cmd.code, cmd.reply.count))

    # --- range checks ----------------------------------------------------------------------------

    def field_range(self, cmd: SerialCommand, f: Field, values: dict) -> tuple | None:
        """(lo, hi) for a field, from the declaration or the profile's parameter table."""
        if f.table:
            table = self.profile.table(cmd.board, f.table)
            if f.key is None:
                return (min(table), max(table)) if table else None
            p = table.get(values.get(f.key))
            return (p.min, p.max) if p else None
        return (f.lo, f.hi) if f.lo is not None else None

    def range_errors(self, cmd: SerialCommand, fields: Iterable[Field], values: dict) -> list[str]:
        errors = []
        for f in fields:
            v = values.get(f.name)
            if v is None:
                continue
            if f.table and f.key is None:
                table = self.profile.table(cmd.board, f.table)
                if v not in table:
                    errors.append(Error(Rule.OUT_OF_RANGE, None, f.name,
                                        f"field '{f.name}': {v} is not a known ID of {f.table} "
                                        f"(profile {self.profile.name})"))
                continue
            rng = self.field_range(cmd, f, values)
            if rng and not rng[0] <= v <= rng[1]:
                errors.append(Error(Rule.OUT_OF_RANGE, None, f.name,
                                    f"field '{f.name}': {v} is outside {rng[0]}..{rng[1]}"))
        return errors

    # --- decode ----------------------------------------------------------------------------------

    def _decode(self, raw: bytes, board: str | None = None, answer_to: str | None = None) -> Decoded:
        if len(raw) < 4 or raw[0] != STX:
            raise GrammarError(_not_a_frame(raw))
        kind = _classify(raw)
        if answer_to == "BV" and kind == "ascii" and len(raw) == BV_REPLY_LEN and (
                raw[1] == 0x30 or (raw[1] == 0x32 and self._bv_estop() == "full")):
            kind = "bv"
        if kind == "request":
            return self._decode_request(raw, board)
        if kind == "binary":
            return self._decode_binary(raw, board, answer_to)
        if kind == "bv":
            return self._decode_bv(raw)
        return self._decode_ascii(raw, board, answer_to)

    def _decode_request(self, raw, board):
        if raw[1:3] == b"BV" and len(raw) == BV_REQUEST_LEN:
            body, etx_at = raw[1:7], 7
        else:
            etx_at = len(raw) - 2
            body = raw[1:etx_at]
        errors = []
        if raw[etx_at] != ETX:
            errors.append(Error(Rule.MALFORMED, etx_at, "etx",
                                f"byte {etx_at}: expected ETX 0x03, got 0x{raw[etx_at]:02X}"))
        expected = lrc(raw[1:etx_at + 1])
        lrc_ok = raw[-1] == expected
        if not lrc_ok:
            errors.append(Error(Rule.BAD_LRC, len(raw) - 1, "lrc",
                                f"byte {len(raw) - 1}: LRC is 0x{raw[-1]:02X}, expected "
                                f"0x{expected:02X} (XOR of bytes 1..{etx_at})"))
        cmd = self.match_code(body, board)
        if cmd is None:
            code = body[:2].decode("latin-1")
            errors.append(Error(Rule.UNKNOWN_COMMAND, 1, "code", f"bytes 1-2: unknown command {code!r}"
                                + (f" on the {board} board" if board else "")))
            return Decoded(raw, "request", code, board, None, (), {}, lrc_ok, tuple(errors),
                           body[2:], syntax_ok=False)
        payload = body[len(cmd.code):]
        offset = 1 + len(cmd.code)
        syntax_ok = True
        try:
            values = cmd.request.parse_fast(payload)
        except PayloadError as exc:
            errors.append(Error(Rule.FIELD_SYNTAX, offset + exc.offset, exc.field,
                                f"byte {offset + exc.offset} (field '{exc.field}'): {exc.message}"))
            values = []
            syntax_ok = False
        fields = dict(zip(cmd.request.names, values))
        if syntax_ok:
            errors.extend(self.range_errors(cmd, cmd.request.fields, fields))
            errors.extend(Error(Rule.CONSTRAINT, None, None, f"fields: {text}")
                          for text, ok in cmd.constraints if not ok(fields))
        return Decoded(raw, "request", cmd.code, cmd.board, None, tuple(values), fields, lrc_ok,
                       tuple(errors), payload, syntax_ok)

    def _decode_ascii(self, raw, board, answer_to):
        flag = raw[1]
        payload = raw[2:-2]
        errors = []
        if raw[-2] != ETX:
            errors.append(Error(Rule.MALFORMED, len(raw) - 2, "etx",
                                f"byte {len(raw) - 2}: expected ETX 0x03, got 0x{raw[-2]:02X}"))
        expected = lrc(raw[1:-1])
        lrc_ok = raw[-1] == expected
        if not lrc_ok:
            errors.append(Error(Rule.BAD_LRC, len(raw) - 1, "lrc",
                                f"byte {len(raw) - 1}: LRC is 0x{raw[-1]:02X}, expected "
                                f"0x{expected:02X} (XOR of FLAG..ETX)"))
        if flag not in FLAG_VALUES:
            errors.append(Error(Rule.MALFORMED, 1, "flag", f"byte 1: 0x{flag:02X} is not a FLAG of §3"))
        values, fields = (), {}
        cmd = self._answered(answer_to, board, errors)
        if cmd is not None:
            reply = cmd.reply
            if isinstance(reply, (AsciiReply, BVReply)) and flag == reply.ok and isinstance(reply, AsciiReply):
                try:
                    values = tuple(reply.payload.parse_fast(payload))
                    fields = dict(zip(reply.payload.names, values))
                    errors.extend(self.range_errors(cmd, reply.payload.fields, fields))
                except PayloadError as exc:
                    errors.append(Error(Rule.FIELD_SYNTAX, 2 + exc.offset, exc.field,
                                        f"byte {2 + exc.offset} (field '{exc.field}'): {exc.message}"))
            elif payload and not isinstance(reply, AsciiReply):
                errors.append(Error(Rule.WRONG_SHAPE, 2, "payload",
                                    f"bytes 2-{len(raw) - 3}: {cmd.code} answers a bare FLAG, "
                                    f"got {len(payload)} payload byte(s)"))
            elif isinstance(reply, BinaryReply):
                if flag == 0x30:
                    errors.append(Error(Rule.WRONG_SHAPE, 1, "flag",
                                        f"byte 1: {cmd.code} answers a binary frame, got FLAG 0x30"))
        return Decoded(raw, "ascii", cmd.code if cmd else None, cmd.board if cmd else board, flag,
                       values, fields, lrc_ok, tuple(errors), payload)

    def _decode_binary(self, raw, board, answer_to):
        errors = []
        num = (raw[1] << 8) | raw[2]
        data = raw[3:-2]
        if num != len(data):
            errors.append(Error(Rule.BAD_LENGTH, 1, "num",
                                f"bytes 1-2: NUM says {num} data byte(s), the frame holds {len(data)}"))
        if raw[-2] != ETX:
            errors.append(Error(Rule.MALFORMED, len(raw) - 2, "etx",
                                f"byte {len(raw) - 2}: expected ETX 0x03, got 0x{raw[-2]:02X}"))
        expected = lrc(data)
        lrc_ok = raw[-1] == expected
        if not lrc_ok:
            errors.append(Error(Rule.BAD_LRC, len(raw) - 1, "lrc",
                                f"byte {len(raw) - 1}: LRC is 0x{raw[-1]:02X}, expected "
                                f"0x{expected:02X} (XOR of the data bytes only)"))
        if len(data) % 2:
            errors.append(Error(Rule.BAD_LENGTH, 3, "data", f"bytes 3-{len(raw) - 3}: {len(data)} "
                                f"data bytes is not a whole number of words"))
        words = struct.unpack(f">{len(data) // 2}H", data[: len(data) // 2 * 2])
        fields = {}
        cmd = self._answered(answer_to, board, errors)
        if cmd is not None:
            reply = cmd.reply
            if not isinstance(reply, BinaryReply):
                errors.append(Error(Rule.WRONG_SHAPE, 1, None,
                                    f"{cmd.code} does not answer in binary ({reply.describe()['kind']})"))
            else:
                want = self.word_count(cmd)
                if len(words) != want:
                    errors.append(Error(Rule.WRONG_SHAPE, 1, "num",
                                        f"{cmd.code} answers {want} word(s) (profile "
                                        f"{self.profile.name}), got {len(words)}"))
                for i, w in enumerate(words):
                    f = reply.word(i) if len(reply.words) > 1 else reply.words[0]
                    if f is None:
                        continue
                    name = f.name if len(reply.words) > 1 else f"{f.name}_{i}"
                    fields[name] = w
                    if f.lo is not None and not f.lo <= w <= f.hi:
                        errors.append(Error(Rule.OUT_OF_RANGE, 3 + 2 * i, name,
                                            f"bytes {3 + 2 * i}-{4 + 2 * i} (word D{i} '{name}'): "
                                            f"{w} is outside {f.lo}..{f.hi}"))
        return Decoded(raw, "binary", cmd.code if cmd else None, cmd.board if cmd else board, None,
                       words, fields, lrc_ok, tuple(errors), data)

    def _decode_bv(self, raw):
        errors = []
        cmd = self.lookup("BV", "drive")
        if raw[14] != ETX:
            errors.append(Error(Rule.MALFORMED, 14, "etx", f"byte 14: expected ETX 0x03, got 0x{raw[14]:02X}"))
        expected = lrc(raw[1:15])
        lrc_ok = raw[15] == expected
        if not lrc_ok:
            errors.append(Error(Rule.BAD_LRC, 15, "lrc",
                                f"byte 15: LRC is 0x{raw[15]:02X}, expected 0x{expected:02X} (XOR of FLAG..ETX)"))
        pos, values = 2, []
        for f in cmd.reply.fields:
            values.append(f.decode_bytes(raw[pos:pos + f.width]))
            pos += f.width
        fields = dict(zip((f.name for f in cmd.reply.fields), values))
        return Decoded(raw, "bv", "BV", "drive", raw[1], tuple(values), fields, lrc_ok,
                       tuple(errors), raw[2:14])

    def _bv_estop(self):
        bv = self.commands["drive"].get("BV")
        return bv.reply.estop if bv is not None else "short"

    def _answered(self, answer_to, board, errors):
        if answer_to is None:
            return None
        cmd = self.match_code(answer_to.encode(), board)
        if cmd is None:
            errors.append(Error(Rule.UNKNOWN_COMMAND, None, None, f"--answer-to {answer_to!r}: unknown command"))
        return cmd

    # --- encode ----------------------------------------------------------------------------------

    def encode_request(self, code: str, values=(), board: str | None = None) -> bytes:
        fast = self.generated.encode_request(code, values, board)
        if fast is not None:
            return fast
        cmd = self.lookup(code, board)
        try:
            payload = cmd.request.build(values)
        except ValueError as exc:
            raise GrammarError(f"{code}: {exc}") from None
        return frame_request_fast(cmd.code.encode() + payload)

    def encode_reply(self, cmd: SerialCommand, values=None, flag: int | None = None) -> bytes:
        """The reply a board sends: `values` for the payload, or just a FLAG (errors, E-stop)."""
        fast = self.generated.encode_reply(cmd, values, flag)
        if fast is not None:
            return fast
        reply = cmd.reply
        if flag is not None and flag != getattr(reply, "ok", None) and not (
                isinstance(reply, BVReply) and values is not None):
            return frame_ascii_reply_fast(flag)
        if isinstance(reply, FlagReply):
            return frame_ascii_reply_fast(reply.ok)
        if isinstance(reply, AsciiReply):
            return frame_ascii_reply_fast(reply.ok, reply.payload.build(values))
        if isinstance(reply, BinaryReply):
            words = list(values)
            return frame_binary_reply_fast(struct.pack(f">{len(words)}H", *words))
        if isinstance(reply, BVReply):
            body = bytearray([reply.ok if flag is None else flag])  # 0x32: the full E-stop form
            for f, v in zip(reply.fields, values):
                body += f.piece(False).build(v)
            body.append(ETX)
            return bytes([STX]) + bytes(body) + bytes([lrc(body)])
        raise GrammarError(f"no reply shape for {cmd.code}")


def _not_a_frame(raw: bytes) -> str:
    if not raw:
        return "no bytes"
    if raw[0] != STX:
        return f"byte 0: expected STX 0x02, got 0x{raw[0]:02X}"
    return f"{len(raw)} byte(s) is too short for a frame (at least STX, one byte, ETX, LRC)"


@lru_cache(maxsize=8)
def serial_grammar(revision: str = MANUAL, profile: Profile | None = None) -> SerialGrammar:
    return SerialGrammar(revision, profile)
