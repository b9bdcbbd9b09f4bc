"""Procedures: the short sequences of requests every tool needs (PROTOCOL.md §4, §5, §6).

- the probe: a harmless read each board answers, to see it is alive;
- setup: how to reach a state a command `requires` (spec/command.py), §5;
- the safe stop: wheels stopped, servo off, position mode (§5); the TCP module's GOCXL;
- snapshot and restore: what the setters change, read before and put back after, derived from
  the grammar's `ReadBack` declarations (PO -> PI, PE -> PD & 0x3F, XB -> XL), plus the power
  board's parameter table (PR, then PW and PF to put it back).

Each is (code, values) data checked against the grammar here; the suite's runner, the fuzz end
checks and the contexts run them, none spells them out.
"""
from __future__ import annotations

from dataclasses import dataclass

PROBE = {"power": "PI", "drive": "AA", "tcp": "STATUS"}

# §5: CZ11 velocity mode, CZ00 position mode; DB11 servo on, DB00 servo off.
SETUP = {
    "velocity_mode": ("CZ", (1, 1)), "position_mode": ("CZ", (0, 0)),
    "servo_on": ("DB", (1, 1)), "servo_off": ("DB", (0, 0)),
}
MOTION_READY = ("velocity_mode", "servo_on")   # what a velocity command needs to move the wheels

SAFE_STOP = {
    "drive": (("BE", (0, 0)), ("DB", (0, 0)), ("CZ", (0, 0))),   # stop, servo off, position mode
    "power": (),
    "tcp": (("GOCXL", ()),),                                     # cancel the move
}

# What a board reads right after power on, where the sources say (§5, §8: X = 0, Y = 0; theta's
# unit is a setting, so it is left out): a board that went silent and reads so again was reset
# (a watchdog reset), not merely slow. The power board's boot state is its parameters' (22, 23).
POWER_ON = {"drive": ("AC1", {"x": 0, "y": 0})}

# The power board's parameters: PR reads them all, PW writes one, PF saves them (§4).
PARAM_TABLES = {"power": ("PR", "PW", "PF")}


def probe_request(grammar, board) -> tuple[str, bytes]:
    """(code, request bytes) of the board's probe, built by its grammar."""
    code = PROBE[board]
    if board == "tcp":
        return code, grammar.encode_request(code)
    return code, grammar.encode_request(code, (), board)


def sample_values(grammar, profile, cmd, pick: str) -> list:
    """Values for every request field of `cmd`: 'mid' (a small, safe value: 0 where allowed, so
    nothing moves, else the range's low end; a table's default), 'lo' or 'hi' of its range.
    A keyed table's IDs take the certain ones (PROTOCOL.md marks the rest [?])."""
    vals = {}
    for f in cmd.request.fields:
        if f.table and f.key is None:
            table = profile.table(cmd.board, f.table)
            certain = [i for i, p in sorted(table.items()) if not p.uncertain] or sorted(table)
            vals[f.name] = certain[-1] if pick == "hi" else certain[0]
            continue
        lo, hi = grammar.field_range(cmd, f, vals) or (0, 0)
        if pick == "mid":
            vals[f.name] = 0 if lo <= 0 <= hi else int(lo)
            if f.table:
                p = profile.table(cmd.board, f.table).get(vals.get(f.key))
                vals[f.name] = p.default if p else int(lo)
        else:
            vals[f.name] = int(lo if pick == "lo" else hi)
    return list(vals.values())


def setup_steps(requires) -> list[tuple[str, tuple]]:
    return [SETUP[r] for r in requires]


def safe_stop(board) -> tuple:
    return SAFE_STOP.get(board, ())


@dataclass(frozen=True)
class Saved:
    """One thing a snapshot read: the setter that puts it back and the values to send."""
    setter: str
    values: tuple
    reader: str
    reader_values: tuple
    shown: int

    @property
    def what(self) -> str:
        return f"{self.setter}{list(self.values)}"


def snapshot_plan(grammar, board, profile) -> list[tuple]:
    """What to read before a run: [(setter command, reader code, reader values, key value)],
    from every enabled whole-value setter with a ReadBack (one-bit setters are covered by their
    whole-value sibling: Po by PO, Pe by PE). Keyed read-backs (XB -> XL) read every parameter
    of the profile's table."""
    plan = []
    for cmd in grammar.enabled(board):
        rb = cmd.read_back
        if rb is None or rb.bit is not None:
            continue
        if rb.key is None:
            plan.append((cmd, rb.reader, (), None))
            continue
        key_field = next(f for f in cmd.request.fields if f.name == rb.key)
        for k in sorted(profile.table(board, key_field.table)):
            plan.append((cmd, rb.reader, (k,), k))
    return plan


def saved_from(cmd, key, reader_fields) -> Saved:
    """A snapshot entry from the reader's answer fields."""
    rb = cmd.read_back
    shown = rb.shown(reader_fields)
    if shown is None:
        raise KeyError(f"{rb.reader} lacks {rb.field}")
    values = {rb.value: shown}
    if rb.key is not None:
        values[rb.key] = key
    ordered = tuple(values[n] for n in cmd.request.names)
    return Saved(cmd.code, ordered, rb.reader, (key,) if rb.key else (), shown)


def check_against(grammar) -> None:
    """Every command a procedure names is declared (spec's tests call this)."""
    for board, code in PROBE.items():
        if board != "tcp":
            grammar.lookup(code, board)
    for code, _ in SETUP.values():
        grammar.lookup(code, "drive")
    for code, _ in SAFE_STOP["drive"]:
        grammar.lookup(code, "drive")
    for codes in PARAM_TABLES.values():
        for code in codes:
            grammar.lookup(code, "power")
