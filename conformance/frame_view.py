"""How a frame reads to a person: its bytes as text (`⟨STX⟩BE100;100⟨ETX⟩ 3f`) and its decoded
fields, from the grammar. Used by the HTML reports; never judges anything."""
from __future__ import annotations

from functools import lru_cache

NAMES = {0x02: "STX", 0x03: "ETX", 0x0A: "LF", 0x0D: "CR", 0x00: "NUL"}


def frame_text(raw: bytes, serial: bool = True) -> str:
    """Printable ASCII as is, control bytes named, the LRC after a final ETX in hex."""
    if not raw:
        return ""
    body, lrc = raw, b""
    if serial and len(raw) >= 3 and raw[0] == 0x02 and raw[-2] == 0x03:
        body, lrc = raw[:-1], raw[-1:]
    out = []
    for b in body:
        if 0x20 <= b < 0x7F:
            out.append(chr(b))
        elif serial and b in NAMES:
            out.append(f"⟨{NAMES[b]}⟩")
        else:
            out.append(f"⟨{b:02x}⟩")
    return "".join(out) + (f" {lrc.hex()}" if lrc else "")


def cut(text: str, n: int) -> str:
    """At most n characters; a cut text ends in `…`."""
    return text if len(text) <= n else text[: max(0, n - 1)] + "…"


@lru_cache(maxsize=8)
def _serial_grammar(revision):
    from tetra_conformance.spec import serial_grammar
    return serial_grammar(revision)


@lru_cache(maxsize=4)
def _tcp_grammar(revision):
    from tetra_conformance.spec.tcp_module import tcp_grammar
    return tcp_grammar(revision)


def split_replies(raw: bytes, command: str | None, revision: str):
    """The frames in what came back (the grammar's stream decoder), as bytes."""
    from tetra_conformance.spec import FramingError, StreamDecoder
    dec = StreamDecoder("reply")
    if command:
        try:
            dec.expect(_serial_grammar(revision).lookup(command).ok_reply_len)
        except Exception:  # an unknown command: cut by the frame's own markers
            pass
    events = dec.feed(raw) + dec.flush()
    return [(e.raw, isinstance(e, FramingError)) for e in events]


def decoded_fields(raw: bytes, board: str, revision: str, answer_to: str | None = None,
                   request: bool = False) -> str:
    """`left=100 right=100` (or the grammar's error), for a frame of a serial board or TCP."""
    if not raw:
        return ""
    try:
        if board == "tcp":
            d = _tcp_grammar(revision).decode(raw.strip())
            fields = getattr(d, "fields", None) or {}
            errors = getattr(d, "errors", ())
            head = d.command or ""
        else:
            d = _serial_grammar(revision).decode(raw, board, None if request else answer_to)
            fields, errors = d.fields, d.errors
            head = d.command if request else (
                f"FLAG 0x{d.flag:02X}" if d.flag is not None else d.kind)
    except Exception as exc:  # a frame the grammar cannot read at all
        return f"not decodable: {exc}"
    parts = [head] if head else []
    parts += [f"{k}={v}" for k, v in list(fields.items())[:12]]
    if len(fields) > 12:
        parts.append("…")
    if errors:
        parts.append("· " + "; ".join(errors))
    return " ".join(parts)
