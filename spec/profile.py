"""Device profiles: what differs between firmware and models, as data (TOML).

A profile file holds only what it changes; `load_profile` lays it over spec/profiles/default.toml.
Errors name the file and the key that is wrong.
"""
from __future__ import annotations

import copy
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT_PROFILE = Path(__file__).with_name("profiles") / "default.toml"
ANSWERS = ("silence", "0x31", "0x30")


def answer_flag(text: str) -> int | None:
    """A profile's answer to malformed input (`bad_lrc`, `unknown_command`, `unframeable`):
    the FLAG to send, or None for silence."""
    return None if text == "silence" else int(text, 16)


ANSWER_DEFAULTS = {"bad_lrc": "0x31", "unknown_command": "0x31", "unframeable": "silence"}


class ProfileError(ValueError):
    pass


@dataclass(frozen=True)
class BoardTiming:
    response_timeout: float   # s from the request's last byte to the answer's first
    inter_byte: float         # s: the longest gap inside one frame (a partial one is dropped)


@dataclass(frozen=True)
class Param:
    id: int
    name: str
    min: int
    max: int
    default: int
    uncertain: bool = False


class Profile:
    """A merged profile. `board(name)` gives that board's section as a dict."""

    def __init__(self, data: dict, source: str):
        self.data = data
        self.source = source
        self.name = data.get("name", "unnamed")
        self.revision = data.get("revision", "manual")
        self._tables: dict = {}
        self._validate()

    def board(self, board: str) -> dict:
        return self.data.get(board, {})

    def get(self, board: str, key: str, default: Any = None) -> Any:
        return self.board(board).get(key, default)

    def table(self, board: str, table: str) -> dict[int, Param]:
        key = (board, table)
        if key not in self._tables:
            raw = self.board(board).get(table, {})
            self._tables[key] = {
                int(k): Param(int(k), v.get("name", f"{table} {k}"), int(v["min"]), int(v["max"]),
                              int(v.get("default", v["min"])), bool(v.get("uncertain", False)))
                for k, v in raw.items()}
        return self._tables[key]

    def timeout_s(self, board: str) -> float:
        return self.timing(board).response_timeout

    # --- typed accessors: every reader of the profile's timing, revision and answers asks here --

    def timing(self, board: str) -> "BoardTiming":
        """The board's time limits in seconds. The TCP module's key is `request_timeout_ms`,
        the serial boards' `response_timeout_ms`: one place knows which."""
        if board == "tcp":
            return BoardTiming(self.get("tcp", "request_timeout_ms", 1000) / 1000.0,
                               self.get("tcp", "piece_gap_ms", 50) / 1000.0)
        return BoardTiming(self.get(board, "response_timeout_ms", 100) / 1000.0,
                           self.get(board, "inter_byte_timeout_ms", 50) / 1000.0)

    def revision_for(self, board: str) -> str:
        """The revision a board of this profile speaks: the TCP module may name its own."""
        if board == "tcp":
            return self.get("tcp", "revision", self.revision)
        return self.revision

    def answer(self, board: str, key: str) -> int | None:
        """The FLAG a board answers malformed input with (`bad_lrc`, `unknown_command`,
        `unframeable`), or None for silence."""
        return answer_flag(self.get(board, key, ANSWER_DEFAULTS[key]))

    def max_frame_len(self, board: str) -> int:
        return self.get(board, "max_frame_len", 64)

    def _validate(self):
        for board in ("power", "drive"):
            sec = self.board(board)
            for key in ("unframeable", "bad_lrc", "unknown_command"):
                if key in sec and sec[key] not in ANSWERS:
                    raise ProfileError(f"{self.source}: [{board}] {key} = {sec[key]!r}: "
                                       f"expected one of {', '.join(ANSWERS)}")
            for table in ("parameters", "conveyor_parameters"):
                for k, v in sec.get(table, {}).items():
                    where = f"{self.source}: [{board}.{table}] {k}"
                    if not str(k).isdigit():
                        raise ProfileError(f"{where}: parameter IDs are whole numbers")
                    if not isinstance(v, dict) or "min" not in v or "max" not in v:
                        raise ProfileError(f"{where}: needs min and max")
                    if not v["min"] <= v.get("default", v["min"]) <= v["max"]:
                        raise ProfileError(f"{where}: default {v.get('default')} is outside "
                                           f"{v['min']}..{v['max']}")


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


_default_cache: Profile | None = None


def default_profile() -> Profile:
    global _default_cache
    if _default_cache is None:
        with open(DEFAULT_PROFILE, "rb") as fh:
            _default_cache = Profile(tomllib.load(fh), "default profile")
    return _default_cache


def load_profile(path: str | Path | None) -> Profile:
    if path is None:
        return default_profile()
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            over = tomllib.load(fh)
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such profile file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: not valid TOML: {exc}") from None
    return Profile(_merge(default_profile().data, over), str(path))
