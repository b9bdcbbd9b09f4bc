"""Typed fields, the vocabulary every command declaration is written in (Scapy's fields_desc).

A field knows its name, unit, range and where the range came from, and two things about bytes:
the construct piece that parses and builds it, and a fast decoder for the same bytes. The fast
decoder exists only because construct costs ~10 µs a frame (../PERF-NOTES.md); it is derived from
the same declaration, and tests/test_grammar_properties.py checks the two always agree.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import construct as c

from .adapters import AsciiNibble, DecimalAscii, PaddedText, SignMagnitude, parse_decimal


class PayloadError(ValueError):
    """A payload that does not match its declaration: names the field and the byte offset."""

    def __init__(self, field: str, offset: int, message: str):
        super().__init__(f"field '{field}' at payload byte {offset}: {message}")
        self.field = field
        self.offset = offset
        self.message = message


@dataclass(frozen=True)
class Field:
    name: str
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    note: str = ""
    uncertain: bool = False  # PROTOCOL.md marks it [?]: a profile may override
    # The range lives in a profile parameter table, looked up by the value of field `key`
    # (PW's DATA by its ID, XB's value by its ID).
    table: str | None = None
    key: str | None = None

    width: ClassVar[int | None] = None  # bytes on the wire; None = delimited or rest of payload
    encoding: ClassVar[str] = ""

    def piece(self, last: bool) -> c.Construct:
        raise NotImplementedError

    def decode_bytes(self, raw: bytes) -> Any:
        raise NotImplementedError

    def describe(self) -> dict:
        out = {"name": self.name, "encoding": self.encoding}
        if self.width:
            out["width"] = self.width
        if self.lo is not None:
            out["range"] = [self.lo, self.hi]
        if self.table:
            out["range_from"] = f"profile table '{self.table}' by {self.key}"
        for attr in ("unit", "note"):
            if getattr(self, attr):
                out[attr] = getattr(self, attr)
        if self.uncertain:
            out["uncertain"] = True
        return out


# --- request payload fields (ASCII) ------------------------------------------------------------

@dataclass(frozen=True)
class Dec(Field):
    """Decimal ASCII, ';' between values (PE63, LD50;5;100;3;20)."""
    encoding: ClassVar[str] = "decimal ASCII"

    def piece(self, last):
        if last:
            return DecimalAscii(c.GreedyBytes)
        return DecimalAscii(c.NullTerminated(c.GreedyBytes, term=b";"))

    def decode_bytes(self, raw):
        return parse_decimal(raw)


@dataclass(frozen=True)
class Digit(Field):
    """One packed decimal digit, no separator (DB11, CZ00, BD's type and pass digits)."""
    width: ClassVar[int] = 1
    encoding: ClassVar[str] = "one ASCII digit"

    def piece(self, last):
        return DecimalAscii(c.Bytes(1))

    def decode_bytes(self, raw):
        if not raw.isdigit():
            raise c.ValidationError(f"{raw!r} is not a digit")
        return raw[0] - 0x30


@dataclass(frozen=True)
class Padded2(Field):
    """Two zero-padded decimal digits (XB's parameter ID: XB05438 is ID 5, value 438)."""
    width: ClassVar[int] = 2
    encoding: ClassVar[str] = "two zero-padded ASCII digits"

    def piece(self, last):
        return DecimalAscii(c.Bytes(2), width=2)

    def decode_bytes(self, raw):
        if not raw.isdigit():
            raise c.ValidationError(f"{raw!r} is not two digits")
        return int(raw)


def offset_byte(value: int) -> int:
    """The byte OffsetByte puts on the wire for `value`: value + '0', wrapping at 256."""
    return (value + 0x30) & 0xFF


@dataclass(frozen=True)
class OffsetByte(Field):
    """One raw byte holding value + '0', wrapping at 256 (§8: the vendor host's PO/PE mask: 5 is
    '5', 10 is ':', 63 is 'o', 255 is '/'). Values 210 and 211 would be STX and ETX."""
    width: ClassVar[int] = 1
    encoding: ClassVar[str] = "one raw byte, value + '0' (wrapping)"

    def piece(self, last):
        return c.ExprAdapter(c.Byte, lambda b, ctx: (b - 0x30) & 0xFF, lambda v, ctx: offset_byte(v))

    def decode_bytes(self, raw):
        return (raw[0] - 0x30) & 0xFF


# --- binary fields -----------------------------------------------------------------------------

@dataclass(frozen=True)
class SignMag16(Field):
    width: ClassVar[int] = 2
    encoding: ClassVar[str] = "16-bit sign-magnitude, big-endian"

    def piece(self, last):
        return SignMagnitude(c.Int16ub, 16)

    def decode_bytes(self, raw):
        v = (raw[0] << 8) | raw[1]
        return -(v & 0x7FFF) if v & 0x8000 else v


@dataclass(frozen=True)
class SignMag32(Field):
    width: ClassVar[int] = 4
    encoding: ClassVar[str] = "32-bit sign-magnitude, big-endian"

    def piece(self, last):
        return SignMagnitude(c.Int32ub, 32)

    def decode_bytes(self, raw):
        v = int.from_bytes(raw, "big")
        return -(v & 0x7FFFFFFF) if v & 0x80000000 else v


@dataclass(frozen=True)
class Word(Field):
    """16-bit big-endian unsigned word (binary "HEX" responses, §2.3)."""
    width: ClassVar[int] = 2
    encoding: ClassVar[str] = "16-bit unsigned, big-endian"
    scale: float = 1.0  # physical value = word * scale (0.1 V, 0.1 A ...)

    def piece(self, last):
        return c.Int16ub

    def decode_bytes(self, raw):
        return (raw[0] << 8) | raw[1]


@dataclass(frozen=True)
class RawByte(Field):
    width: ClassVar[int] = 1
    encoding: ClassVar[str] = "raw byte"

    def piece(self, last):
        return c.Byte

    def decode_bytes(self, raw):
        return raw[0]


@dataclass(frozen=True)
class Nibble(Field):
    """A 4-bit value on the wire as 0x30 + value (AA DATA4..7)."""
    width: ClassVar[int] = 1
    encoding: ClassVar[str] = "0x30 + 4-bit value"

    def piece(self, last):
        return AsciiNibble(c.Byte)

    def decode_bytes(self, raw):
        if not 0x30 <= raw[0] <= 0x3F:
            raise c.ValidationError(f"byte 0x{raw[0]:02X} is not 0x30 + a 4-bit value")
        return raw[0] - 0x30


@dataclass(frozen=True)
class Text10(Field):
    """A number right-aligned in 10 space-padded ASCII characters (AC0, AC1)."""
    width: ClassVar[int] = 10
    encoding: ClassVar[str] = "10 ASCII characters, right-aligned"
    decimals: int = 0

    def piece(self, last):
        return PaddedText(10, self.decimals)

    def decode_bytes(self, raw):
        return _padded_text(self.decimals)._decode(raw, None, self.name)


@lru_cache(maxsize=None)
def _padded_text(decimals: int) -> PaddedText:
    return PaddedText(10, decimals)  # one adapter per precision, not one per decoded field


class Payload:
    """An ordered list of fields and the construct Struct built from it.

    `parse` is construct; `parse_fast` walks the same field list without construct. Both raise
    PayloadError naming the field and the offset of the first byte that is wrong.
    """

    def __init__(self, *fields: Field):
        self.fields = fields
        self.names = tuple(f.name for f in fields)
        self._built: dict = {}  # values -> bytes (build is pure)
        last = len(fields) - 1
        self.construct = c.Struct(*(f.name / f.piece(i == last) for i, f in enumerate(fields)))
        widths = [f.width for f in fields]
        self.fixed_len = sum(widths) if all(w is not None for w in widths) else None

    def __bool__(self):
        return bool(self.fields)

    def parse(self, raw: bytes) -> dict:
        stream = io.BytesIO(raw)
        try:
            parsed = self.construct.parse_stream(stream)
        except c.ConstructError as exc:
            name = _field_from_path(str(exc), self.names)
            raise PayloadError(name, 0, _plain(exc)) from None
        values = {k: parsed[k] for k in self.names}
        consumed = stream.tell()
        if consumed != len(raw):
            raise PayloadError(self.names[-1] if self.names else "-", consumed,
                               f"{len(raw) - consumed} unexpected trailing byte(s)")
        return values

    def parse_fast(self, raw: bytes) -> list:
        values = []
        pos = 0
        n = len(raw)
        last = len(self.fields) - 1
        for i, f in enumerate(self.fields):
            w = f.width
            if w is not None:
                end = pos + w
                if end > n:
                    raise PayloadError(f.name, pos, f"needs {w} byte(s), {n - pos} left")
            elif i == last:
                end = n
            else:
                end = raw.find(b";", pos)
                if end < 0:
                    raise PayloadError(f.name, pos, "no ';' after this value")
            chunk = raw[pos:end]
            try:
                values.append(f.decode_bytes(chunk))
            except (c.ValidationError, ValueError) as exc:
                raise PayloadError(f.name, pos, _plain(exc)) from None
            pos = end + 1 if (w is None and i != last) else end
        if pos != n:
            name = self.fields[-1].name if self.fields else "-"
            raise PayloadError(name, pos, f"{n - pos} unexpected trailing byte(s)")
        return values

    def build(self, values) -> bytes:
        if not isinstance(values, dict):
            values = list(values)
            if len(values) != len(self.fields):
                raise ValueError(f"expected {len(self.fields)} value(s) "
                                 f"({', '.join(self.names) or 'none'}), got {len(values)}")
            values = dict(zip(self.names, values))
        # Boards answer the same values over and over and fuzzing reuses boundary values:
        # construct's build costs ~15 us, a dict lookup well under one.
        try:
            key = tuple((values[n].__class__, values[n]) for n in self.names)  # 1 is not 1.0
            hit = self._built.get(key)
        except (KeyError, TypeError):
            key = hit = None
        if hit is not None:
            return hit
        try:
            out = self.construct.build(values)
        except c.ConstructError as exc:
            raise ValueError(_plain(exc)) from None
        if key is not None:
            if len(self._built) > 4096:
                self._built.clear()
            self._built[key] = out
        return out

    def describe(self) -> list:
        return [f.describe() for f in self.fields]


def _plain(exc: Exception) -> str:
    return str(exc).split("\n")[-1].strip()


def _field_from_path(message: str, names) -> str:
    for name in names:
        if f"-> {name}" in message:
            return name
    return names[0] if names else "-"


# What each field type can carry on the wire, whatever its declared range (strategies draw
# within it; conformance cases only exceed a range where the wire still allows it).
WIRE_LIMITS = {
    Dec: (-2147483647, 2147483647), Digit: (0, 9), Padded2: (0, 99), OffsetByte: (0, 255),
    SignMag16: (-32767, 32767), SignMag32: (-2147483647, 2147483647),
    Word: (0, 65535), RawByte: (0, 255), Nibble: (0, 15), Text10: (-99999999, 999999999),
}
