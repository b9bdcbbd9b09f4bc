"""What a serial command declaration is: one row of PROTOCOL.md §4/§5 as data.

A declaration names its code, board, request payload, response shape, source and revisions.
Everything else (the reference boards' answers, conformance cases, fuzz inputs, `spec export`)
reads these objects; nothing keeps a second table of commands.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Tuple

from .fields import Field, Payload

from .revisions import NAMES as ALL_REVISIONS  # noqa: E402  (the table of revisions: spec/revisions.py)

MANUAL = "manual"          # the vendor manual (seeds/), the base revision
REV_240125 = "2024-01-25"  # the vendor's TCP/IP revision of 2024-01-25


# --- response shapes ----------------------------------------------------------------------------

@dataclass(frozen=True)
class FlagReply:
    """A bare FLAG (§2.2): `02 30 03 33`. `ok` is the FLAG that means success."""
    ok: int = 0x30
    kind: str = "ascii"

    def describe(self):
        return {"kind": "flag", "ok_flag": f"0x{self.ok:02X}"}


@dataclass(frozen=True)
class AsciiReply:
    """FLAG then an ASCII (or fixed-position) payload (AA, AC0, AC1, XL, PB, CS, CP)."""
    payload: Payload
    kind: str = "ascii"
    ok: int = 0x30

    @property
    def fixed_len(self):
        return self.payload.fixed_len

    def describe(self):
        out = {"kind": "flag+payload", "fields": self.payload.describe()}
        if self.fixed_len is not None:
            out["payload_bytes"] = self.fixed_len
        return out


@dataclass(frozen=True)
class BinaryReply:
    """Binary "HEX" words, counted by NUM (§2.3). `words` names D0, D1, ... in order.

    `count` is how many words the reference board sends; where the sources disagree the
    profile overrides it (`binary_words` in a profile). A reader decodes by NUM, whatever it is.
    """
    words: Tuple[Field, ...]
    count: int
    kind: str = "binary"
    count_note: str = ""

    def word(self, i: int) -> Field | None:
        return self.words[i] if i < len(self.words) else None

    def describe(self):
        return {"kind": "binary", "words": self.count,
                "fields": [w.describe() for w in self.words],
                **({"count_note": self.count_note} if self.count_note else {})}


@dataclass(frozen=True)
class BVReply:
    """16 bytes while running. With the E-stop engaged (§2.4, §8): `estop` "short" is only
    `02 32 03 31` [field]; "full" the 16-byte frame with FLAG 0x32 [host]."""
    fields: Tuple[Field, ...]
    kind: str = "bv"
    ok: int = 0x30
    estop: str = "short"

    def describe(self):
        return {"kind": "bv", "bytes": 16,
                "estop_reply": "02 32 03 31" if self.estop == "short" else "16 bytes, FLAG 0x32",
                "fields": [f.describe() for f in self.fields]}


Reply = FlagReply | AsciiReply | BinaryReply | BVReply


@dataclass(frozen=True)
class Variant:
    """The declaration under another reading of a disputed fact (spec/settings.py, PROTOCOL.md
    §8): a profile whose setting `setting` is `value` gets this request and/or reply instead of
    the declared ones (which are the default's reading). The grammar resolves it once per profile."""
    setting: str
    value: object
    request: Payload | None = None
    reply: object = None   # a Reply, or a function of the declared reply (to change one part)
    notes: str = ""
    constraints: Tuple[Tuple[str, object], ...] = ()  # added to the command's (see SerialCommand)

    def reply_for(self, declared):
        if self.reply is None:
            return declared
        return self.reply(declared) if callable(self.reply) else self.reply


def variant(setting, value, request=None, reply=None, notes="", constraints=()):
    """Declaration helper: `request` a tuple of fields, as for `command`."""
    return Variant(setting, value, Payload(*request) if request is not None else None, reply, notes,
                   tuple(constraints))


@dataclass(frozen=True)
class ReadBack:
    """Where what a setter sets can be read (§4, §5): the reader command and its answer field.
    `value` names the setter field holding what was set; `key` a setter field the reader's
    request takes too (XB's id -> XL's id); `bit` a setter field naming the one bit it sets
    (Po, Pe); `mask` the bits of the reader's field that carry it (PD's power status holds the
    regulators in bits 0-5)."""
    reader: str
    field: str
    value: str
    key: str | None = None
    bit: str | None = None
    mask: int | None = None

    def request_values(self, setter: dict) -> tuple:
        return (setter[self.key],) if self.key else ()

    def shown(self, reader: dict):
        v = reader.get(self.field)
        return v & self.mask if self.mask is not None and v is not None else v

    def expected(self, setter: dict, before=None):
        """What the reader must show after the setter: `before` is its reading, for a one-bit setter."""
        if self.bit is None:
            return setter[self.value]
        b = 1 << setter[self.bit]
        return (before | b) if setter[self.value] else (before & ~b)


@dataclass(frozen=True, repr=False)
class SerialCommand:
    code: str                 # 'PE', 'Pe', 'AC0': exactly the bytes after STX
    board: str                # 'power' | 'drive'
    title: str
    section: str              # where PROTOCOL.md / the manual states it
    source: str               # doc / ex / host / field, as PROTOCOL.md tags it
    request: Payload
    reply: Reply
    revisions: Tuple[str, ...] = ALL_REVISIONS
    extension: bool = False   # §4.2 vendor-host set: only when the profile enables it
    motion: bool = False      # moves the robot: --no-motion skips it on hardware
    binary_request: bool = False  # BV: a fixed-length binary frame, not ASCII
    notes: str = ""
    uncertain: bool = False
    answers: bool = True      # every serial command answers (§1)
    persistent: bool = False  # writes device parameters or flash: a fuzz campaign on hardware
                              # sends it only with --allow-writes
    # State the command needs to be carried out (§5): servo_on, servo_off, velocity_mode,
    # position_mode. Without it the board answers 0x32 or, for velocity, OK and no motion.
    requires: Tuple[str, ...] = ()
    # Rules across fields, as (text, predicate over the field dict): a request breaking one is
    # understood but refused with 0x32, like a value out of range.
    constraints: Tuple[Tuple[str, object], ...] = ()
    read_back: ReadBack | None = None  # where what it sets shows (the fuzz oracle checks it)
    # Other readings of a disputed fact (§8), and the setting that must hold for the board to
    # answer the command at all: (setting key, value), e.g. ("drive.pe_command", "answered").
    variants: Tuple[Variant, ...] = ()
    enabled_by: Tuple[str, object] | None = None

    def __repr__(self):
        return f"<{self.board} {self.code}>"

    @property
    def key(self) -> str:
        return f"{self.board}.{self.code}"

    @property
    def ok_reply_len(self) -> int | None:
        """Length of the success answer's frame when it is fixed (BV's 16 bytes, the
        fixed-position AA/PB/CS/CP answers), else None. Such answers may hold 0x03, so whoever
        cuts a reply stream gives this to StreamDecoder.expect() after seeing the request."""
        if isinstance(self.reply, BVReply):
            return 16
        if isinstance(self.reply, AsciiReply) and self.reply.fixed_len is not None:
            return self.reply.fixed_len + 4  # STX, FLAG ... ETX, LRC
        return None

    def describe(self) -> dict:
        out = {
            "board": self.board, "code": self.code, "title": self.title,
            "section": self.section, "source": self.source,
            "revisions": list(self.revisions),
            "request": {"encoding": "binary, 9 bytes" if self.binary_request else "ASCII",
                        "fields": self.request.describe()},
            "response": self.reply.describe(),
        }
        if self.requires:
            out["requires"] = list(self.requires)
        if self.constraints:
            out["constraints"] = [text for text, _ in self.constraints]
        for flag in ("extension", "motion", "persistent", "uncertain"):
            if getattr(self, flag):
                out[flag] = True
        if self.notes:
            out["notes"] = self.notes
        return out


def command(code, board, title, section, source, request=(), reply=FlagReply(), **kw):
    """Declaration helper: `request` is a tuple of fields, made into a Payload here."""
    return SerialCommand(code=code, board=board, title=title, section=section, source=source,
                         request=Payload(*request), reply=reply, **kw)
