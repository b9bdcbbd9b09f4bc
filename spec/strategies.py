"""Hypothesis strategies derived from the grammar: none is written per command.

    from tetra_conformance.spec.strategies import requests, replies
    @given(requests(board="drive"))
    def test_my_client(req): ...

Each strategy draws a command the grammar declares, then values from its fields' ranges (the
profile's parameter tables for PW/XB), with the range ends weighted in, and builds the frame
through the grammar. Integrators import these to drive their own code.
"""
from __future__ import annotations

from dataclasses import dataclass

from hypothesis import strategies as st

from .command import AsciiReply, BinaryReply, BVReply, FlagReply, SerialCommand
from .fields import WIRE_LIMITS, Field, Text10, Word
from .grammar import BOARDS, SerialGrammar, serial_grammar

@dataclass(frozen=True)
class Example:
    """A drawn frame with what went into it."""
    command: SerialCommand
    values: tuple
    raw: bytes
    flag: int | None = None


def bounded(lo, hi) -> st.SearchStrategy:
    """Integers in [lo, hi] with the ends and their neighbours drawn often (boundary values)."""
    edges = sorted({v for v in (lo, lo + 1, hi - 1, hi, 0) if lo <= v <= hi})
    return st.one_of(st.sampled_from(edges), st.integers(lo, hi))


def field_values(grammar: SerialGrammar, cmd: SerialCommand, fields) -> st.SearchStrategy:
    """A dict of values for `fields`, respecting every range (table ranges depend on the key)."""

    @st.composite
    def draw(draw_):
        values = {}
        for f in fields:
            rng = grammar.field_range(cmd, f, values)
            if f.table and f.key is None:
                values[f.name] = draw_(st.sampled_from(sorted(grammar.profile.table(cmd.board, f.table))))
                continue
            lo, hi = rng if rng else WIRE_LIMITS[type(f)]
            wlo, whi = WIRE_LIMITS[type(f)]
            lo, hi = max(lo, wlo), min(hi, whi)
            if isinstance(f, Text10) and f.decimals:
                values[f.name] = draw_(bounded(-9999999, 99999999)) / 10
            else:
                values[f.name] = draw_(bounded(int(lo), int(hi)))
        return values

    # cross-field rules (CZ's same mode for both wheels): a request breaking one is not valid
    return draw().filter(lambda v: all(ok(v) for _, ok in cmd.constraints)) if cmd.constraints \
        else draw()


def commands(board: str | None = None, grammar: SerialGrammar | None = None) -> st.SearchStrategy:
    g = grammar or serial_grammar()
    boards = [board] if board else list(BOARDS)
    return st.sampled_from([c for b in boards for c in g.commands[b].values()])


def requests(board: str | None = None, grammar: SerialGrammar | None = None,
             command: str | None = None) -> st.SearchStrategy[Example]:
    """Valid request frames for any declared command, values in range."""
    g = grammar or serial_grammar()
    base = st.just(g.lookup(command, board)) if command else commands(board, g)

    def one(cmd):
        return field_values(g, cmd, cmd.request.fields).map(
            lambda vals: Example(cmd, tuple(vals.values()),
                                 g.encode_request(cmd.code, list(vals.values()), cmd.board)))

    return base.flatmap(one)


def replies(board: str | None = None, grammar: SerialGrammar | None = None,
            command: str | None = None) -> st.SearchStrategy[Example]:
    """Valid success replies for any declared command, with their shape's values."""
    g = grammar or serial_grammar()
    base = st.just(g.lookup(command, board)) if command else commands(board, g)

    def one(cmd):
        reply = cmd.reply
        if isinstance(reply, FlagReply):
            vals = st.just({})
        elif isinstance(reply, AsciiReply):
            vals = field_values(g, cmd, reply.payload.fields)
        elif isinstance(reply, BVReply):
            vals = field_values(g, cmd, reply.fields)
        else:
            n = g.word_count(cmd)
            fields = [reply.word(i) or Word(f"d{i}") for i in range(n)] if len(reply.words) > 1 \
                else [reply.words[0]] * n
            vals = st.tuples(*(_word(f) for f in fields)).map(
                lambda t: {f"d{i}": v for i, v in enumerate(t)})
        return vals.map(lambda v: Example(cmd, tuple(v.values()),
                                          g.encode_reply(cmd, list(v.values())), getattr(reply, "ok", None)))

    return base.flatmap(one)


def _word(f: Field):
    lo, hi = (f.lo, f.hi) if f.lo is not None else (0, 65535)
    return bounded(int(lo), int(hi))
