"""What a target string names: our reference board or module, a serial device or pyserial URL,
or HOST:PORT of a TCP/IP module. One reading of it for check, fuzz and record."""
from __future__ import annotations

from dataclasses import dataclass


class AddressError(ValueError):
    pass


@dataclass(frozen=True)
class Address:
    kind: str                  # reference | model | serial | tcp
    text: str
    host: str | None = None
    port: int | None = None

    @property
    def url(self) -> str:
        return self.text


def parse_target(text: str | None, board: str, own=("reference",)) -> Address:
    """`own`: the names of targets we start ourselves (fuzz also knows `model`)."""
    if text in (None, *own):
        return Address(text or "reference", text or "reference")
    if board == "tcp":
        host, _, port = text.rpartition(":")
        if not host or not port.isdigit():
            raise AddressError(f"TCP target {text!r}: expected HOST:PORT")
        return Address("tcp", text, host, int(port))
    return Address("serial", text)
