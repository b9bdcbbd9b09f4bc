"""construct adapters for the protocol's own encodings.

Each adapter does one encoding and is tested on its own (tests/test_adapters.py); the command
declarations in power_board.py and drive_board.py only combine them. Parse errors raise
construct's ValidationError with a message naming what was wrong, so callers can report the
field and byte that broke.
"""
from __future__ import annotations

import construct as c


class DecimalAscii(c.Adapter):
    """Decimal ASCII integer: optional '-', digits, no '+', no spaces (PROTOCOL.md §2.1)."""

    def __init__(self, subcon, width: int | None = None):
        super().__init__(subcon)
        self.width = width  # zero-padded fixed width on build (XB's two-digit ID)

    def _decode(self, obj, context, path):
        return parse_decimal(bytes(obj), path)

    def _encode(self, obj, context, path):
        text = str(int(obj))
        if self.width is not None:
            if obj < 0 or len(text) > self.width:
                raise c.ValidationError(f"{obj} does not fit {self.width} digits", path=path)
            text = text.rjust(self.width, "0")
        return text.encode("ascii")


def parse_decimal(raw: bytes, path: str = "") -> int:
    """The one place decimal ASCII syntax is decided; the fast path reuses it."""
    body = raw[1:] if raw[:1] == b"-" else raw
    if not body or not body.isdigit():
        raise c.ValidationError(f"{raw!r} is not a decimal number", path=path)
    return int(raw)


class SignMagnitude(c.Adapter):
    """Sign-magnitude integer: the top bit is the sign, the rest the magnitude (§2.4).

    -500 is 0x81F4 in 16 bits, not the two's complement 0xFE0C.
    """

    def __init__(self, subcon, bits: int):
        super().__init__(subcon)
        self.bits = bits
        self.sign = 1 << (bits - 1)

    def _decode(self, obj, context, path):
        return -(obj & (self.sign - 1)) if obj & self.sign else obj

    def _encode(self, obj, context, path):
        magnitude = abs(int(obj))
        if magnitude >= self.sign:
            raise c.ValidationError(f"{obj} does not fit {self.bits}-bit sign-magnitude", path=path)
        return magnitude | self.sign if obj < 0 else magnitude


class AsciiNibble(c.Adapter):
    """A 4-bit value sent as the byte 0x30 + value (the AA bumper and E-stop bytes, §5)."""

    def _decode(self, obj, context, path):
        if not 0x30 <= obj <= 0x3F:
            raise c.ValidationError(f"byte 0x{obj:02X} is not 0x30 + a 4-bit value", path=path)
        return obj - 0x30

    def _encode(self, obj, context, path):
        if not 0 <= obj <= 15:
            raise c.ValidationError(f"{obj} is not a 4-bit value", path=path)
        return 0x30 + obj


class PaddedText(c.Adapter):
    """A number right-aligned in a fixed-width space-padded ASCII field (AC0, AC1, §5).

    `decimals` digits after the point; the value is an int for 0 decimals, else a float.
    """

    def __init__(self, width: int, decimals: int = 0):
        super().__init__(c.Bytes(width))
        self.width = width
        self.decimals = decimals

    def _decode(self, obj, context, path):
        text = bytes(obj).decode("ascii", "replace").strip(" ")
        try:
            if self.decimals == 0:
                return parse_decimal(text.encode(), path)
            whole, _, frac = text.partition(".")
            if len(frac) != self.decimals or not frac.isdigit():
                raise ValueError
            parse_decimal(whole.encode() if whole not in ("", "-") else b"0", path)
            return float(text)
        except (ValueError, c.ValidationError):
            raise c.ValidationError(
                f"{bytes(obj)!r} is not a {self.width}-character number with {self.decimals} decimals",
                path=path) from None

    def _encode(self, obj, context, path):
        text = f"{obj:.{self.decimals}f}" if self.decimals else str(int(obj))
        if len(text) > self.width:
            raise c.ValidationError(f"{text} is wider than {self.width} characters", path=path)
        return text.rjust(self.width).encode("ascii")
