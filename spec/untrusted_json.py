"""JSON read from a file a user gave (a grammar snapshot, a finding file): a number may have at
most MAX_DIGITS digits (Python's int() refuses past 4300 and is slow well before), nesting is
bounded by the interpreter's recursion limit; what is wrong comes back as one JsonInputError."""
from __future__ import annotations

import json

MAX_DIGITS = 40


class JsonInputError(ValueError):
    """`syntax`: the text is not JSON at all (else a number too long or nesting too deep)."""

    def __init__(self, text: str, syntax: bool = False):
        super().__init__(text)
        self.syntax = syntax


def loads(text: str):
    try:
        return json.loads(text, parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise JsonInputError(f"line {exc.lineno} column {exc.colno}: {exc.msg}", syntax=True) from None
    except RecursionError:
        raise JsonInputError("nested too deep") from None


def _bounded_int(text):
    if len(text) > MAX_DIGITS:
        raise JsonInputError(f"a number of {len(text)} digits (at most {MAX_DIGITS})")
    return int(text)
