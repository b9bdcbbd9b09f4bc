"""A Wireshark dissector (Lua) generated from the grammar, and the link header of serial
packets in a pcapng export.

    export_wireshark(revision, profile) -> the text of tetra.lua

Nothing here is written per command: the generated file is

  1. the grammar's facts as Lua data, read from the declarations at one revision under one
     profile: every serial command's request fields and reply shape (ranges, the profile's
     parameter tables, binary word counts, BV's E-stop form, which commands the profile
     answers), every TCP command's parameters and data, the framing constants, the FLAG table,
     the rule ids of spec/rules.py (one expert item each);
  2. one Lua decoder per field type (`FIELD_TYPES` below: a field type without one makes
     the export fail, it is never guessed);
  3. the frame shapes (spec/wireshark_engine.lua: stream cutting as spec/stream.py and
     spec/tcp_stream.py do it, the four serial frame shapes and the TCP message as
     spec/grammar.py and spec/tcp_module.py decode them, pairing as captures/replay.py pairs).

tests/test_wireshark.py runs the real tshark with the generated file over exported captures and
compares every frame with the grammar's own decode.
"""
from __future__ import annotations

import itertools
import struct
from dataclasses import dataclass
from pathlib import Path

from .command import AsciiReply, BinaryReply, BVReply, FlagReply
from .fields import (WIRE_LIMITS, Dec, Digit, Nibble, OffsetByte, Padded2, RawByte, SignMag16,
                     SignMag32, Text10, Word)
from .framing import BV_REPLY_LEN, BV_REQUEST_LEN, BYTE_TIME, ETX, FLAG_MEANING, STX, Flag
from .grammar import ALL_COMMANDS, BOARDS, _classify, serial_grammar
from .profile import Profile, default_profile
from .rules import Rule
from .stream import capture_decoder
from .tcp_module import COMMANDS as TCP_COMMANDS
from .tcp_module import (END_MARKER, KILL_TEXT, MAX_DIGITS, NAK, PORT, SEPARATOR, START_MARKER,
                         tcp_grammar)
from .tcp_stream import WHITESPACE as FRAMER_WHITESPACE, TcpFramer

# --- the serial link header of a pcapng export (captures/pcapng.py writes it) ------------------

LINKTYPE_USER0 = 147    # DLT_USER0: the first of the sixteen link types pcap leaves to users
LINKTYPE_SERIAL = LINKTYPE_USER0  # ours; the dissector checks the header's magic before it reads
SERIAL_MAGIC = b"TETRA"
SERIAL_VERSION = 1
BOARD_CODES = {"power": 1, "drive": 2}
DIRECTION_CODES = {"host_to_board": 0, "board_to_host": 1}
_HEADER = struct.Struct(f"<{len(SERIAL_MAGIC)}sBBB")
SERIAL_HEADER_LEN = _HEADER.size


def serial_header(board: str, direction: str) -> bytes:
    """The bytes before each serial piece: magic, version, board, direction."""
    return _HEADER.pack(SERIAL_MAGIC, SERIAL_VERSION, BOARD_CODES[board], DIRECTION_CODES[direction])


# --- the rule ids as expert items: (group, severity) in Wireshark's terms ----------------------

EXPERT = {
    Rule.BAD_LRC: ("CHECKSUM", "ERROR"),
    Rule.MALFORMED: ("MALFORMED", "ERROR"),
    Rule.FIELD_SYNTAX: ("MALFORMED", "ERROR"),
    Rule.UNKNOWN_COMMAND: ("PROTOCOL", "WARN"),
    Rule.OUT_OF_RANGE: ("PROTOCOL", "WARN"),
    Rule.CONSTRAINT: ("PROTOCOL", "WARN"),
    Rule.BAD_LENGTH: ("PROTOCOL", "WARN"),
    Rule.WRONG_SHAPE: ("PROTOCOL", "WARN"),
    Rule.STRAY_BYTES: ("PROTOCOL", "WARN"),
    Rule.RESTARTED: ("PROTOCOL", "WARN"),
    Rule.OVERLONG: ("MALFORMED", "WARN"),
    Rule.UNANSWERED: ("SEQUENCE", "WARN"),
    Rule.UNSOLICITED_ANSWER: ("SEQUENCE", "WARN"),
    Rule.LATE_ANSWER: ("SEQUENCE", "WARN"),
}

# --- one Lua decoder per field type: function(s, f) -> value or nil, why --------------------
# `s` is the field's bytes as a Lua string, `f` its declaration (f.decimals for Text10). Each
# mirrors the field's decode_bytes (spec/fields.py); the ftype is what Wireshark shows it as.


@dataclass(frozen=True)
class LuaFieldType:
    name: str
    ftype: str          # a ProtoField constructor: int64, uint8, uint16, int32, double
    decode: str


_DEC = """function(s, f)
  local body = s:sub(1, 1) == "-" and s:sub(2) or s
  if body == "" or body:find("[^0-9]") then return nil, q(s) .. " is not a decimal number" end
  return tonumber(s)
end"""

FIELD_TYPES = {
    Dec: LuaFieldType("dec", "int64", _DEC),
    Digit: LuaFieldType("digit", "uint8", """function(s, f)
  if not s:find("^[0-9]$") then return nil, q(s) .. " is not a digit" end
  return s:byte(1) - 48
end"""),
    Padded2: LuaFieldType("padded2", "uint8", """function(s, f)
  if not s:find("^[0-9][0-9]$") then return nil, q(s) .. " is not two digits" end
  return tonumber(s)
end"""),
    OffsetByte: LuaFieldType("offset_byte", "uint8", """function(s, f)
  return (s:byte(1) - 48) % 256
end"""),
    SignMag16: LuaFieldType("signmag16", "int32", """function(s, f)
  local v = s:byte(1) * 256 + s:byte(2)
  if v >= 32768 then v = -(v - 32768) end
  return v
end"""),
    SignMag32: LuaFieldType("signmag32", "int32", """function(s, f)
  local v = ((s:byte(1) * 256 + s:byte(2)) * 256 + s:byte(3)) * 256 + s:byte(4)
  if v >= 2147483648 then v = -(v - 2147483648) end
  return v
end"""),
    Word: LuaFieldType("word", "uint16", """function(s, f)
  return s:byte(1) * 256 + s:byte(2)
end"""),
    RawByte: LuaFieldType("raw_byte", "uint8", """function(s, f)
  return s:byte(1)
end"""),
    Nibble: LuaFieldType("nibble", "uint8", """function(s, f)
  local b = s:byte(1)
  if b < 48 or b > 63 then return nil, string.format("byte 0x%02X is not 0x30 + a 4-bit value", b) end
  return b - 48
end"""),
    Text10: LuaFieldType("text10", "int64", """function(s, f)
  local t = s:gsub("^ +", ""):gsub(" +$", "")
  local bad = q(s) .. " is not a " .. #s .. "-character number with " .. f.decimals .. " decimals"
  if f.decimals == 0 then
    local body = t:sub(1, 1) == "-" and t:sub(2) or t
    if body == "" or body:find("[^0-9]") then return nil, bad end
    return tonumber(t)
  end
  local whole, frac = t:match("^([^.]*)%.(.*)$")
  if not whole or #frac ~= f.decimals or not frac:find("^[0-9]+$") then return nil, bad end
  local w = whole:sub(1, 1) == "-" and whole:sub(2) or whole
  if w:find("[^0-9]") then return nil, bad end
  return tonumber(t)
end"""),
}

# TCP fields (spec/tcp_module.py TField.type): function(text, f, response) -> value (or nil), err
# where err is nil or {rule, why}; as TcpGrammar._value decides.
TCP_FIELD_TYPES = {
    "name": LuaFieldType("name", "string", """function(t, f, response)
  if #t < 1 or #t > G.max_name_len or t:find("[^A-Za-z0-9_%-]") then
    return t, {RULE.FIELD_SYNTAX, q(t) .. " is not a plain name (letters, digits, _ and -, at most " .. G.max_name_len .. ")"}
  end
  return t
end"""),
    "int": LuaFieldType("int", "int64", """function(t, f, response)
  if #t > G.max_digits + 1 or not t:find("^%-?[0-9]+$") then
    return nil, {RULE.FIELD_SYNTAX, q(t) .. " is not a whole number (of at most " .. G.max_digits .. " digits)"}
  end
  return tonumber(t)
end"""),
    "float": LuaFieldType("float", "double", """function(t, f, response)
  if #t > 2 * G.max_digits or not (t:find("^%-?[0-9]+$") or t:find("^%-?[0-9]+%.[0-9]+$")) then
    return nil, {RULE.FIELD_SYNTAX, q(t) .. " is not a number (of at most " .. 2 * G.max_digits .. " characters)"}
  end
  if response and not t:find("^%-?[0-9]+%.[0-9][0-9][0-9]$") then
    return tonumber(t), {RULE.FIELD_SYNTAX, q(t) .. " must be printed with exactly three decimals (§6)"}
  end
  return tonumber(t)
end"""),
}

# Where several declarations share one field name (PE's mask on both boards, a TCP request's
# and response's `location`), Wireshark needs one type: the widest.
_WIDTH = {"uint8": 1, "uint16": 2, "int32": 3, "int64": 4, "double": 5, "string": 6}
_WIDEST = {1: "uint8", 2: "uint16", 3: "int32", 4: "int64", 5: "double", 6: "string"}
CONSTRAINT_DOMAIN_MAX = 1 << 16  # value combinations a cross-field rule is tabulated over


class WiresharkExportError(ValueError):
    """The grammar holds something the generator has no Lua for (a new field type)."""


def export_wireshark(revision: str | None = None, profile: Profile | None = None) -> str:
    """The dissector for `revision` (default: the profile's) under `profile` (default: default)."""
    return _Generator(profile or default_profile(), revision).text()


def engine_path() -> Path:
    return Path(__file__).with_name("wireshark_engine.lua")


class _Generator:
    def __init__(self, profile: Profile, revision: str | None):
        self.profile = profile
        self.revision = revision or profile.revision
        self.serial = serial_grammar(self.revision, profile)
        self.tcp = tcp_grammar(revision or profile.revision_for("tcp"))
        self.fields: dict[str, dict] = {}   # abbrev -> {name, ftype, blurb}
        self.unchecked: list[str] = []      # cross-field rules no table could hold

    # --- the field registry --------------------------------------------------------------------

    def field(self, abbrev, name, ftype, blurb=""):
        have = self.fields.get(abbrev)
        if have is None:
            self.fields[abbrev] = {"name": name, "ftype": ftype, "blurb": blurb}
        elif have["ftype"] != ftype:
            have["ftype"] = _WIDEST[max(_WIDTH[have["ftype"]], _WIDTH[ftype])]
        return abbrev

    @staticmethod
    def _blurb(f):
        """What Wireshark shows as the field's description: encoding, range, unit, note."""
        bits = [getattr(f, "encoding", "") or getattr(f, "type", "")]
        if f.lo is not None:
            bits.append(f"{f.lo}..{f.hi}")
        if getattr(f, "table", None):
            bits.append(f"range from the profile's table '{f.table}'")
        for attr in ("unit", "note"):
            if getattr(f, attr, ""):
                bits.append(getattr(f, attr))
        return "; ".join(b for b in bits if b)

    # --- serial ----------------------------------------------------------------------------------

    def serial_field(self, code, f):
        kind = FIELD_TYPES.get(type(f))
        if kind is None:
            raise WiresharkExportError(f"no Lua decoder for field type {type(f).__name__} "
                                       f"({code}.{f.name}): add one to spec/wireshark.py FIELD_TYPES")
        ftype = "double" if isinstance(f, Text10) and f.decimals else kind.ftype
        label = f.name + (f" ({f.unit})" if f.unit else "")
        abbrev = self.field(f"tetra_serial.{code}.{f.name}", label, ftype, self._blurb(f))
        out = {"name": f.name, "type": kind.name, "width": f.width, "lo": f.lo, "hi": f.hi,
               "abbr": abbrev}
        if isinstance(f, Text10):
            out["decimals"] = f.decimals
        if f.table:
            out["table"] = f.table
            out["key"] = f.key
        return out

    def serial_command(self, cmd):
        fields = [self.serial_field(cmd.code, f) for f in cmd.request.fields]
        reply = cmd.reply
        if isinstance(reply, FlagReply):
            shape = {"shape": "flag", "ok": reply.ok}
        elif isinstance(reply, AsciiReply):
            shape = {"shape": "ascii", "ok": reply.ok,
                     "fields": [self.serial_field(cmd.code, f) for f in reply.payload.fields]}
        elif isinstance(reply, BinaryReply):
            shape = {"shape": "binary", "count": self.serial.word_count(cmd),
                     "single": len(reply.words) == 1,
                     "words": [self.serial_field(cmd.code, f) for f in reply.words]}
        elif isinstance(reply, BVReply):
            shape = {"shape": "bv", "ok": reply.ok, "estop": reply.estop,
                     "fields": [self.serial_field(cmd.code, f) for f in reply.fields]}
        else:
            raise WiresharkExportError(f"no Lua frame shape for {cmd.code}'s reply {type(reply).__name__}")
        return {"code": cmd.code, "title": cmd.title, "request": fields, "reply": shape,
                "enabled": self.serial.answers(cmd), "ok_len": cmd.ok_reply_len,
                "refused": self._refused(cmd)}

    def _refused(self, cmd):
        """Each cross-field rule as the value combinations it refuses, keyed 'v1;v2;...', over
        every value the wire can carry (CZ: 10 x 10 digits; a one-byte mask: 256); the smaller
        of the refused and the allowed sets is written (`fails` says which). A rule over fields
        too wide to tabulate is listed in the file's header as not checked."""
        if not cmd.constraints:
            return None
        fields = cmd.request.fields
        domains = [range(int(WIRE_LIMITS[type(f)][0]), int(WIRE_LIMITS[type(f)][1]) + 1) for f in fields]
        size = 1
        for d in domains:
            size *= len(d)
        if size > CONSTRAINT_DOMAIN_MAX:
            self.unchecked.extend(f"{cmd.board}.{cmd.code}: {text}" for text, _ in cmd.constraints)
            return None
        out = []
        for text, ok in cmd.constraints:
            bad, good = {}, {}
            for combo in itertools.product(*domains):
                key = ";".join(map(str, combo))
                (good if ok(dict(zip((f.name for f in fields), combo))) else bad)[key] = True
            fails = len(bad) <= len(good)
            out.append({"text": text, "fails": fails, "keys": bad if fails else good})
        return out

    def serial_data(self):
        boards = {}
        for b in BOARDS:
            boards[b] = {code: self.serial_command(c) for code, c in self.serial.commands[b].items()}
        tables = {}
        for b in BOARDS:
            names = {f["table"] for c in boards[b].values()
                     for f in c["request"] + c["reply"].get("fields", []) + c["reply"].get("words", [])
                     if f.get("table")}
            tables[b] = {t: {pid: [p.min, p.max] for pid, p in self.profile.table(b, t).items()}
                         for t in sorted(names)}
        answers = {b: {k: self.profile.answer(b, k) for k in ("bad_lrc", "unknown_command")}
                   for b in BOARDS}
        return boards, tables, answers

    # --- tcp -------------------------------------------------------------------------------------

    def tcp_field(self, code, f):
        kind = TCP_FIELD_TYPES.get(f.type)
        if kind is None:
            raise WiresharkExportError(f"no Lua decoder for TCP field type {f.type!r} ({code}.{f.name})")
        label = f.name + (f" ({f.unit})" if f.unit else "")
        abbrev = self.field(f"tetra_tcp.{code}.{f.name}", label, kind.ftype, self._blurb(f))
        out = {"name": f.name, "type": f.type, "lo": f.lo, "hi": f.hi, "optional": f.optional,
               "rep": f.repeat, "abbr": abbrev}
        if f.values:
            out["values"] = {v: True for v, _ in f.values}
            out["values_text"] = ", ".join(f"{v} ({m})" for v, m in f.values)
        return out

    def tcp_data(self):
        silent = self.profile.tcp_silent()
        out = {}
        for code, c in self.tcp.commands.items():
            out[code] = {"code": code, "mod": c.mod, "title": c.title, "answers": c.answers,
                         "silent": code in silent,
                         "params": [self.tcp_field(code, f) for f in c.params],
                         "data": [self.tcp_field(code, f) for f in c.data],
                         "variants": [[self.tcp_field(code, f) for f in fs] for _, fs in c.data_by_param]}
        return out

    # --- the file --------------------------------------------------------------------------------

    def constants(self):
        request_min = min(b for b in range(256) if _classify(bytes((STX, b))) == "request")
        flags = [b for b in range(256) if _classify(bytes((STX, b))) == "ascii"]
        req, rep = capture_decoder("request"), capture_decoder("reply")
        return {
            "revision": self.revision, "tcp_revision": self.tcp.revision, "profile": self.profile.name,
            "STX": STX, "ETX": ETX, "request_min": request_min, "flag_min": min(flags),
            "flag_ok": int(Flag.OK), "flag_refused": int(Flag.PROCESSING_FAIL),
            "flag_max": max(flags), "bv_request_len": BV_REQUEST_LEN,
            # the command of the 16-byte reply, and the one KILL's text answers (TcpGrammar.decode)
            "bv_code": next(c.code for c in ALL_COMMANDS if isinstance(c.reply, BVReply)),
            "bv_board": next(c.board for c in ALL_COMMANDS if isinstance(c.reply, BVReply)),
            "kill_command": next(c.code for c in TCP_COMMANDS if c.answers == "kill-text"),
            "bv_reply_len": BV_REPLY_LEN, "max_frame_len": req.max_frame_len,
            "max_binary_len": rep.max_binary_len,
            "flags": {int(f): True for f in FLAG_MEANING},
            "linktype": LINKTYPE_SERIAL, "user0": LINKTYPE_USER0, "magic": SERIAL_MAGIC,
            "version": SERIAL_VERSION, "header_len": SERIAL_HEADER_LEN,
            "boards": {v: k for k, v in BOARD_CODES.items()},
            "directions": {v: k for k, v in DIRECTION_CODES.items()},
            "port": PORT, "start": START_MARKER, "end": END_MARKER, "sep": SEPARATOR, "nak": NAK,
            "kill": KILL_TEXT.encode("latin-1"), "kill_word": KILL_TEXT.strip().encode("latin-1"),
            "end_word": END_MARKER[len(SEPARATOR):], "framer_ws": FRAMER_WHITESPACE,
            # TcpGrammar.decode strips what str.strip() strips of the latin-1 text
            "strip_ws": bytes(i for i in range(256) if chr(i).isspace()),
            "tcp_max_len": TcpFramer().max_len, "max_name_len": self.tcp.max_name_len,
            "max_digits": MAX_DIGITS,
            "tcp_unknown_silent": self.profile.get("tcp", "unknown_command", "NAK") == "silence",
            # late answers, as replay judges them (spec/exchange.py timing_errors)
            "byte_time": BYTE_TIME,
            "timeout": {b: self.profile.timing(b).response_timeout for b in (*BOARDS, "tcp")},
        }

    def text(self) -> str:
        boards, tables, answers = self.serial_data()
        tcp = self.tcp_data()
        consts = self.constants()
        rules = [{"id": r.value, "key": r.name, "group": g, "severity": s} for r, (g, s) in EXPERT.items()]
        flag_names = {int(f): m for f, m in FLAG_MEANING.items()}
        fields = [{"abbr": a, **v} for a, v in sorted(self.fields.items())]
        head = [
            "-- tetra.lua: a Wireshark dissector for the TETRA-DS V control protocol.",
            "-- Generated from the grammar of tetra-conformance by",
            f"--   tetra-conform spec export --format wireshark --revision {self.revision} "
            f"--profile {self.profile.name}",
            "-- Do not edit: regenerate it. Load it with",
            "--   wireshark -X lua_script:tetra.lua capture.pcapng",
            "-- or copy it to the personal Lua plugins folder (~/.local/lib/wireshark/plugins/).",
            f"-- Serial revision {self.revision}, TCP revision {self.tcp.revision}, profile "
            f"{self.profile.name}.",
        ]
        if self.unchecked:
            head.append("-- Cross-field rules not checked here (too many value combinations):")
            head += [f"--   {u}" for u in self.unchecked]
        parts = [
            "\n".join(head), "",
            "local G = " + lua(consts),
            "local FLAG_NAMES = " + lua(flag_names),
            "local FIELD_DEFS = " + lua(fields),
            "local RULE_DEFS = " + lua(rules),
            "local SERIAL = " + lua(boards),
            "local TABLES = " + lua(tables),
            "local ANSWERS = " + lua(answers),
            "local TCP = " + lua(tcp),
            "local RULE = {}",
            "for _, r in ipairs(RULE_DEFS) do RULE[r.key] = r.id end",
            _Q,
            "local FIELD_TYPES = {",
            *(f"  {t.name} = {_indent(t.decode)}," for t in FIELD_TYPES.values()),
            "}",
            "local TCP_FIELD_TYPES = {",
            *(f"  {t.name} = {_indent(t.decode)}," for t in TCP_FIELD_TYPES.values()),
            "}",
            engine_path().read_text(),
        ]
        return "\n".join(parts)


# q(s): a field's bytes as the error texts show them (printable ASCII as is, else \\xNN)
_Q = """local function q(s)
  return "'" .. s:gsub("[^ -~]", function(c) return string.format("\\\\x%02x", c:byte()) end) .. "'"
end"""


def _indent(code: str) -> str:
    return code.replace("\n", "\n  ")


def lua(value, depth=0) -> str:
    """A Python value as a Lua literal (dicts as tables, lists as arrays, None as nil)."""
    if value is None:
        return "nil"
    if value is True or value is False:
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):  # text people read: UTF-8
        return _lua_str(value.encode("utf-8"))
    if isinstance(value, bytes):  # bytes on the wire, byte for byte
        return _lua_str(value)
    pad = "\n" + "  " * (depth + 1)
    if isinstance(value, (list, tuple)):
        if not value:
            return "{}"
        inner = [lua(v, depth + 1) for v in value]
        return "{" + (", ".join(inner) if depth > 1 else pad + ("," + pad).join(inner)) + "}"
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = [f"[{lua(k)}] = {lua(v, depth + 1)}" for k, v in value.items() if v is not None]
        return "{" + (", ".join(items) if depth > 1 else pad + ("," + pad).join(items)) + "}"
    raise TypeError(f"no Lua literal for {type(value).__name__}")


def _lua_str(data: bytes) -> str:
    out = []
    for b in data:
        c = chr(b)
        if c in '"\\':
            out.append("\\" + c)
        elif 32 <= b < 127:
            out.append(c)
        else:
            out.append(f"\\{b:03d}")
    return '"' + "".join(out) + '"'
