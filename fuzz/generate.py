"""Fuzz inputs made from the grammar with a seeded generator (Hypothesis is too slow for a hot
loop: ~0.7 ms an example, against a few microseconds here). Same seed, same inputs.

Serial: valid frames with boundary and extreme values, and mutations of them: bad LRC,
truncation, duplication, byte flips, oversized and empty fields, wrong separators, non-ASCII
bytes, unknown commands, a new STX in the middle, garbage between frames, over-long frames, and
one byte at a time with gaps. TCP: valid requests and mutations: LEN off, wrong markers, bad
numbers, long fields, non-ASCII, unknown commands, split and batched writes.
"""
from __future__ import annotations

import random

from tetra_conformance.spec.fields import WIRE_LIMITS
from tetra_conformance.spec.framing import frame_request_fast as _seal  # STX body ETX, a correct LRC

from .inputs import FuzzInput


class SafetyFilter:
    """Commands withheld from hardware: picked like any other (so a campaign's inputs do not
    depend on the flags), counted, and replaced by an allowed one. The summary lists them with
    the flag that would send them."""

    def _filter(self, commands, allow_motion, allow_writes, writes):
        self.all_cmds = list(commands)
        self.withheld = {}
        self._flag = {}
        for c in self.all_cmds:
            if c.motion and not allow_motion:
                self._flag[c.code] = "--allow-motion"
            elif getattr(c, writes) and not allow_writes:
                self._flag[c.code] = "--allow-writes"
        return [c for c in self.all_cmds if c.code not in self._flag]

    def _pick(self, rnd):
        cmd = rnd.choice(self.all_cmds)
        if cmd.code in self._flag:
            n = self.withheld.setdefault(cmd.code, [0, self._flag[cmd.code]])
            n[0] += 1
            cmd = rnd.choice(self.cmds)
        return cmd


class SerialGenerator(SafetyFilter):
    # Inputs that wait out (parts of) an inter-byte timeout leave a real link idle; on one they
    # come this much less often (simulated time makes them free in-process).
    PAUSED = {"truncate", "byte-by-byte"}
    REAL_LINK_PAUSED_SHARE = 0.1

    def __init__(self, grammar, board, profile, allow_motion=True, allow_writes=True, real_link=False):
        self.g = grammar
        self.board = board
        self.profile = profile
        self.cmds = self._filter(grammar.enabled(board), allow_motion, allow_writes, "persistent")
        if not self.cmds:
            raise ValueError(f"no {board} command left to fuzz with")
        self.inter_byte = profile.timing(board).inter_byte
        self.max_frame_len = profile.max_frame_len(board)
        known = {c.code for b in ("power", "drive") for c in grammar.commands[b].values()}
        self.unknown = [a + b for a in "ABCDEFGHIJKLMNOPQRSTUVWXYZ" for b in "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
                        if a + b not in known and not any(k.startswith(a + b) for k in known)]
        self.mutations = [
            ("valid", 8, self._valid), ("bad-lrc", 2, self._bad_lrc), ("truncate", 0.3, self._truncate),
            ("duplicate", 1, self._duplicate), ("flip", 2, self._flip), ("oversize", 1, self._oversize),
            ("empty-field", 1, self._empty_field), ("separator", 1, self._separator),
            ("non-ascii", 1, self._non_ascii), ("unknown", 1, self._unknown), ("new-stx", 1, self._new_stx),
            ("garbage-between", 1, self._garbage_between), ("overlong", 1, self._overlong),
            ("byte-by-byte", 0.5, self._byte_by_byte),
        ]
        self._names = [m[0] for m in self.mutations]
        self._weights = [m[1] * (self.REAL_LINK_PAUSED_SHARE if real_link and m[0] in self.PAUSED else 1)
                         for m in self.mutations]
        self._fns = {m[0]: m[2] for m in self.mutations}

    # --- values -------------------------------------------------------------------------------

    def values(self, rnd, cmd):
        for _ in range(20):  # cross-field rules (CZ11/CZ00): draw again until they hold
            vals = self._draw(rnd, cmd)
            if all(ok(vals) for _, ok in cmd.constraints):
                break
        return list(vals.values())

    def _draw(self, rnd, cmd):
        vals = {}
        for f in cmd.request.fields:
            if f.table and f.key is None:
                vals[f.name] = rnd.choice(sorted(self.profile.table(cmd.board, f.table)))
                continue
            lo, hi = self.g.field_range(cmd, f, vals) or WIRE_LIMITS[type(f)]
            r = rnd.random()
            vals[f.name] = int(lo if r < 0.25 else hi if r < 0.5 else rnd.randint(int(lo), int(hi)))
        return vals

    def frame(self, rnd, cmd=None):
        cmd = cmd or self._pick(rnd)
        return cmd, self.g.encode_request(cmd.code, self.values(rnd, cmd), self.board)

    # --- inputs -------------------------------------------------------------------------------

    def case(self, rnd) -> FuzzInput:
        name = rnd.choices(self._names, self._weights)[0]
        return self._fns[name](rnd)

    def _one(self, kind, cmd, data, pause=0.0):
        return FuzzInput(kind, ((data, pause),), cmd.code if cmd else None)

    def _valid(self, rnd):
        cmd, raw = self.frame(rnd)
        return self._one("valid", cmd, raw)

    def _bad_lrc(self, rnd):
        cmd, raw = self.frame(rnd)
        return self._one("bad-lrc", cmd, raw[:-1] + bytes([raw[-1] ^ rnd.randint(1, 255)]))

    def _truncate(self, rnd):
        cmd, raw = self.frame(rnd)
        # the board drops the partial frame after the inter-byte timeout: wait past it
        return self._one("truncate", cmd, raw[:rnd.randint(1, len(raw) - 1)], 1.5 * self.inter_byte)

    def _duplicate(self, rnd):
        cmd, raw = self.frame(rnd)
        return self._one("duplicate", cmd, raw + raw)

    def _flip(self, rnd):
        cmd, raw = self.frame(rnd)
        body = bytearray(raw[1:-2])
        for _ in range(rnd.randint(1, 3)):
            i = rnd.randrange(len(body))
            body[i] ^= 1 << rnd.randrange(8)
        out = _seal(bytes(body)) if rnd.random() < 0.7 else _seal(bytes(body))[:-2] + raw[-2:]
        return self._one("flip", cmd, out)

    def _ascii_frame(self, rnd):
        for _ in range(10):
            cmd, raw = self.frame(rnd)
            if not cmd.binary_request and cmd.request.fields:
                return cmd, raw
        return None, None

    def _oversize(self, rnd):
        cmd, raw = self._ascii_frame(rnd)
        if cmd is None:
            return self._valid(rnd)
        body = raw[1:-2]
        digits = str(rnd.choice([10**9, 10**12, 2**31, 2**32 + 1, 10**15])).encode()
        head = len(cmd.code)
        return self._one("oversize", cmd, _seal(body[:head] + digits + body[head:]))

    def _empty_field(self, rnd):
        cmd, raw = self._ascii_frame(rnd)
        if cmd is None:
            return self._valid(rnd)
        body = raw[1:-2]
        head = len(cmd.code)
        parts = body[head:].split(b";")
        parts[rnd.randrange(len(parts))] = b""
        return self._one("empty-field", cmd, _seal(body[:head] + b";".join(parts)))

    def _separator(self, rnd):
        cmd, raw = self._ascii_frame(rnd)
        if cmd is None or b";" not in raw:
            return self._bad_lrc(rnd)
        sep = rnd.choice([b",", b":", b" ", b";;", b"."])
        return self._one("separator", cmd, _seal(raw[1:-2].replace(b";", sep, 1)))

    def _non_ascii(self, rnd):
        cmd, raw = self.frame(rnd)
        body = bytearray(raw[1:-2])
        body.insert(rnd.randint(len(cmd.code), len(body)), rnd.randint(0x80, 0xFF))
        return self._one("non-ascii", cmd, _seal(bytes(body)))

    def _unknown(self, rnd):
        code = rnd.choice(self.unknown).encode()
        tail = rnd.choice([b"", b"1", b"0;0", b"12;34"])
        return FuzzInput("unknown", ((_seal(code + tail), 0.0),), None)

    def _new_stx(self, rnd):
        cmd, raw = self.frame(rnd)
        _, other = self.frame(rnd)
        return self._one("new-stx", cmd, other[:rnd.randint(2, max(2, len(other) - 2))] + raw)

    def _garbage_between(self, rnd):
        cmd, raw = self.frame(rnd)
        cmd2, raw2 = self.frame(rnd)
        junk = bytes(rnd.choice(b"\x00\xff\x55\xaaAZ09;\x7f") for _ in range(rnd.randint(1, 6)))
        return FuzzInput("garbage-between", ((raw + junk + raw2, 0.0),), cmd.code)

    def _overlong(self, rnd):
        n = self.max_frame_len + rnd.randint(1, 40)
        cmd = rnd.choice(self.cmds)
        body = cmd.code.encode() + b"9" * (n - len(cmd.code) - 3)
        return self._one("overlong", cmd, _seal(body))

    def _byte_by_byte(self, rnd):
        cmd, raw = self.frame(rnd)
        gap = self.inter_byte / 10  # well inside the inter-byte timeout
        return FuzzInput("byte-by-byte", tuple((raw[i:i + 1], gap if i < len(raw) - 1 else 0.0)
                                               for i in range(len(raw))), cmd.code)


NAME_CHARS = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-"


class TcpGenerator(SafetyFilter):
    def __init__(self, grammar, profile, allow_motion=True, allow_writes=True):
        self.g = grammar
        self.cmds = self._filter(grammar.commands.values(), allow_motion, allow_writes, "changes_state")
        self.mutations = [
            ("valid", 8, self._valid), ("len-off", 2, self._len_off), ("markers", 2, self._markers),
            ("bad-number", 2, self._bad_number), ("long-field", 1, self._long_field),
            ("non-ascii", 1, self._non_ascii), ("unknown", 1, self._unknown),
            ("split", 2, self._split), ("batched", 2, self._batched), ("empty-field", 1, self._empty),
            # the hazards of a server built the way the vendor built its own (§8)
            ("few-params", 1, self._few_params), ("many-tokens", 0.5, self._many_tokens),
            ("long-name", 1, self._long_name), ("huge", 0.3, self._huge),
            ("split-pause", 0.15, self._split_pause), ("connections", 0.3, self._connections),
        ]
        self._names = [m[0] for m in self.mutations]
        self._weights = [m[1] for m in self.mutations]
        self._fns = {m[0]: m[2] for m in self.mutations}

    def params(self, rnd, cmd):
        out = []
        for f in cmd.params:
            if f.optional and rnd.random() < 0.5:
                break
            if f.values:
                out.append(rnd.choice(f.values)[0])
            elif f.type == "name":
                out.append("".join(rnd.choice(NAME_CHARS) for _ in range(rnd.randint(1, 12))))
            elif f.type == "int":
                lo, hi = (f.lo, f.hi) if f.lo is not None else (-1000, 1000)
                out.append(rnd.choice([lo, hi, rnd.randint(int(lo), int(hi))]))
            else:
                lo, hi = (f.lo, f.hi) if f.lo is not None else (-100.0, 100.0)
                out.append(round(rnd.choice([lo, hi, rnd.uniform(lo, hi)]), 3))
        return out

    def request(self, rnd, cmd=None):
        cmd = cmd or self._pick(rnd)
        return cmd, self.g.encode_request(cmd.code, self.params(rnd, cmd))

    def case(self, rnd) -> FuzzInput:
        name = rnd.choices(self._names, self._weights)[0]
        return self._fns[name](rnd)

    def _one(self, kind, cmd, data):
        return FuzzInput(kind, ((data, 0.0),), cmd.code if cmd else None)

    def _valid(self, rnd):
        cmd, raw = self.request(rnd)
        return self._one("valid", cmd, raw)

    def _len_off(self, rnd):
        cmd, raw = self.request(rnd)
        parts = raw.split(b",")
        parts[1] = str(int(parts[1]) + rnd.choice([-1, 1, 5])).encode()
        return self._one("len-off", cmd, b",".join(parts))

    def _markers(self, rnd):
        cmd, raw = self.request(rnd)
        parts = raw.split(b",")
        parts[0] = rnd.choice([b"SD", b"D", b"ds", b"DS DS"])
        return self._one("markers", cmd, b",".join(parts))

    def _bad_number(self, rnd):
        cmd, raw = self.request(rnd)
        parts = raw.split(b",")
        i = rnd.choice([1, 2] + list(range(4, len(parts) - 1)))
        parts[i] = rnd.choice([b"x", b"1.2.3", b"--1", b"1e", b"nan", b""])
        return self._one("bad-number", cmd, b",".join(parts))

    def _long_field(self, rnd):
        named = [c for c in self.cmds if any(f.type == "name" for f in c.params)]
        if not named:
            return self._valid(rnd)
        cmd = rnd.choice(named)
        params = [("".join(rnd.choice(NAME_CHARS) for _ in range(rnd.choice([33, 48, 64, 65, 200])))
                   if f.type == "name" else p) for f, p in zip(cmd.params, self.params(rnd, cmd))]
        return self._one("long-field", cmd, self.g.encode_request(cmd.code, params))

    def _non_ascii(self, rnd):
        cmd, raw = self.request(rnd)
        i = rnd.randint(3, len(raw) - 3)
        return self._one("non-ascii", cmd, raw[:i] + bytes([rnd.randint(0x80, 0xFF)]) + raw[i:])

    def _unknown(self, rnd):
        code = "".join(rnd.choice("ABCDEFGHIJKLMNOPQRSTUVWXYZ") for _ in range(rnd.randint(2, 6)))
        if code in self.g.commands:
            code += "Q"
        return FuzzInput("unknown", ((self.g.frame(rnd.choice([1, 2]), code), 0.0),), None)

    def _empty(self, rnd):
        cmd, raw = self.request(rnd)
        parts = raw.split(b",")
        parts.insert(rnd.randint(1, len(parts) - 1), b"")
        return self._one("empty-field", cmd, b",".join(parts))

    def _few_params(self, rnd):
        """A known command missing its last parameters, LEN counting what is there (a server
        that reads the missing ones reads NULL)."""
        with_params = [c for c in self.cmds if c.params]
        cmd = rnd.choice(with_params)
        params = self.params(rnd, cmd)[:rnd.randrange(len(cmd.params))]
        return self._one("few-params", cmd, self.g.frame(cmd.mod, cmd.code, params))

    def _many_tokens(self, rnd):
        """More than the vendor's 16 tokens: a command with extra parameters."""
        cmd = rnd.choice(self.cmds)
        params = self.params(rnd, cmd) + ["0"] * rnd.randint(14, 20)
        return self._one("many-tokens", cmd, self.g.frame(cmd.mod, cmd.code, params))

    def _long_name(self, rnd):
        """A valid name longer than the vendor's 15-character token slots."""
        named = [c for c in self.cmds if any(f.type == "name" for f in c.params)]
        if not named:
            return self._valid(rnd)
        cmd = rnd.choice(named)
        params = [("".join(rnd.choice(NAME_CHARS) for _ in range(rnd.randint(16, 30)))
                   if f.type == "name" else p) for f, p in zip(cmd.params, self.params(rnd, cmd))]
        return self._one("long-name", cmd, self.g.encode_request(cmd.code, params))

    def _huge(self, rnd):
        """A request of more than 4096 bytes (the vendor's read buffer)."""
        cmd, raw = self.request(rnd)
        parts = raw.split(b",")
        parts.insert(len(parts) - 1, b"9" * rnd.randint(4100, 5000))
        return self._one("huge", cmd, b",".join(parts))

    def _split_pause(self, rnd):
        """A request in two segments 20-300 ms apart (a server that takes one read as one
        request answers NAK twice)."""
        cmd, raw = self.request(rnd)
        cut = rnd.randrange(1, len(raw))
        return FuzzInput("split-pause", ((raw[:cut], rnd.uniform(0.02, 0.3)), (raw[cut:], 0.0)), cmd.code)

    def _connections(self, rnd):
        """Not bytes: a connection opened and closed, then a new client must be answered in
        time (the 1,200-connection churn runs once, as an end check)."""
        return FuzzInput("connections", (), "1")

    def _split(self, rnd):
        cmd, raw = self.request(rnd)
        cuts = sorted(rnd.sample(range(1, len(raw)), min(3, len(raw) - 1)))
        pieces = [raw[a:b] for a, b in zip([0] + cuts, cuts + [len(raw)])]
        return FuzzInput("split", tuple((p, 0.003 if i < len(pieces) - 1 else 0.0)
                                        for i, p in enumerate(pieces)), cmd.code)

    def _batched(self, rnd):
        reqs = [self.request(rnd) for _ in range(rnd.randint(2, 5))]
        return FuzzInput("batched", ((b"".join(r for _, r in reqs), 0.0),), reqs[0][0].code)
