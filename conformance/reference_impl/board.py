"""What every serial board model shares: framing, verdicts on a request, faults, scheduling.

Rules of this file (as h11/_state.py keeps its own):
- A model takes bytes and the current time (`now`, seconds, from whoever drives it) and returns
  bytes. It never sleeps, never reads a clock, never touches a port or a file except the state
  file it is given.
- Every reply is built by the grammar (spec.grammar.SerialGrammar.encode_reply) from values the
  board's handler returns; a handler never writes bytes itself.
- Faults change what goes out here, in one place, so a board's handlers stay correct.

Drive a model with `receive(data, now)`, then `poll(now)` for what is due to be written, and
`next_deadline()` for when to call `poll` again (delayed or split answers).
"""
from __future__ import annotations

import json
from pathlib import Path

from tetra_conformance.spec import FramingError, StreamDecoder, default_profile, serial_grammar
from tetra_conformance.spec.exchange import SerialJudge
from tetra_conformance.spec import untrusted_json
from tetra_conformance.spec.framing import Flag, binary_header, is_binary_reply, lrc
from tetra_conformance.spec.schema import Int, Map, Obj, Str

from .faults import check_faults

# The saved parameters (PF/XD) in a state folder: {table: {"id": value}}, checked when read back.
STATE_MAX_BYTES = 1 << 20
STATE_FILE = Obj({t: Map(Int(-2**31, 2**31 - 1), key=Str(6, printable=True), max_items=10_000)
                  for t in ("parameters", "conveyor_parameters")}, plain_extra=False)

OK, ERR, FAIL = Flag.OK, Flag.PROTOCOL_ERROR, Flag.PROCESSING_FAIL
REBOOT_SILENCE_S = 1.5   # reboot-after-garbage: a watchdog reset takes this long


class Flagged(tuple):
    """A handler's answer with state and a FLAG other than OK (BV's 16-byte E-stop form, §8)."""

    def __new__(cls, flag, values):
        return super().__new__(cls, (flag, values))


class BoardModel:
    board = ""

    def __init__(self, profile=None, faults=(), state_dir: str | Path | None = None,
                 revision: str | None = None, now: float = 0.0):
        self._init_args = dict(profile=profile, faults=faults, state_dir=state_dir, revision=revision)
        self.profile = profile or default_profile()
        self.grammar = serial_grammar(revision or self.profile.revision, self.profile)
        self.faults = check_faults(faults, self.board)
        self.state_dir = Path(state_dir) if state_dir else None
        # spec.exchange says what a board must answer; the board carries out what it understood
        self.judge = SerialJudge(self.grammar, self.board, self.profile)
        self.timeout, self.inter_byte_timeout = self.judge.timeout, self.judge.inter_byte
        self._decoder = StreamDecoder("request", max_frame_len=self.judge.max_frame_len,
                                      inter_byte_timeout=self.inter_byte_timeout)
        self._outbox: list[tuple[float, bytes]] = []
        self._enabled = {c.code for c in self.grammar.enabled(self.board)}
        self.hung = False
        self._reboot_at = None   # reboot-after-garbage: when the reset is over
        self.last_command_at = now
        self.now = now

    # --- the sans-I/O surface ------------------------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        if self._rebooting(now):
            return   # nobody listens during a reset
        self.advance(now)
        for ev in self._decoder.feed(data, now):
            if isinstance(ev, FramingError):
                self._on_framing_error(ev, now)
            else:
                self._on_frame(ev.raw, now)
            if self._reboot_at is not None:
                return

    def poll(self, now: float) -> bytes:
        if self._rebooting(now):
            return b""
        self.advance(now)
        due = [b for t, b in self._outbox if t <= now]
        self._outbox = [(t, b) for t, b in self._outbox if t > now]
        return b"".join(due)

    def next_deadline(self) -> float | None:
        return min((t for t, _ in self._outbox), default=None)

    def reopen(self, now: float) -> None:
        """The host closed and reopened the port: partial input is gone, a hung board recovers."""
        self._decoder = StreamDecoder("request", max_frame_len=self._decoder.max_frame_len,
                                      inter_byte_timeout=self.inter_byte_timeout)
        self.hung = False

    def advance(self, now: float) -> None:
        """Let time pass: subclasses integrate motion, fill logs, fire watchdogs."""
        self.now = max(self.now, now)

    def _rebooting(self, now: float) -> bool:
        """reboot-after-garbage: silent until the reset is over, then as at power on."""
        if self._reboot_at is None:
            return False
        if now < self._reboot_at:
            return True
        self.__init__(now=self._reboot_at, **self._init_args)   # power on: what was saved stays
        return False

    # --- verdicts --------------------------------------------------------------------------------

    def _on_framing_error(self, ev: FramingError, now):
        if "hang-after-garbage" in self.faults:
            self.hung = True
            return
        if "reboot-after-garbage" in self.faults:   # the firmware's watchdog resets the board
            self._reboot_at = now + REBOOT_SILENCE_S
            self._outbox.clear()
            return
        e = self.judge.expected_answer(ev)
        answer = e.flag if e.what == "flag" else None
        if "malformed-0x30" in self.faults and answer is not None:
            answer = OK
        if answer is not None:
            self._send(self.grammar.encode_reply(self._any_flag_cmd(), flag=answer), now)

    def _on_frame(self, raw: bytes, now):
        if self.hung:
            return
        d = self.grammar.decode(raw, self.board)
        e = self.judge.expected_for(d)
        if not e.understood:
            answer = e.flag if e.what == "flag" else None
            if "unknown-silent" in self.faults and d.lrc_ok and d.command not in self._enabled:
                answer = None
            if "malformed-0x30" in self.faults and answer is not None:
                answer = OK
            if answer is not None:
                self._send(self.grammar.encode_reply(self._any_flag_cmd(), flag=answer), now)
            return
        self.last_command_at = now
        cmd = self.grammar.lookup(d.command, self.board)
        if d.errors and "no-range-checks" in self.faults:
            # the fault accepts what it should refuse: a bare 0x30, nothing carried out
            self._send(self.grammar.encode_reply(self._any_flag_cmd(), flag=OK), now)
            return
        if d.errors:
            result = e.flag  # refused: spec says with what (0x32)
        else:
            result = getattr(self, "cmd_" + cmd.code)(d.fields, now)
        if isinstance(result, Flagged):
            reply = self.grammar.encode_reply(cmd, result[1], flag=result[0])
        elif isinstance(result, int):
            reply = self.grammar.encode_reply(cmd, flag=result)
        else:
            reply = self.grammar.encode_reply(cmd, result)
        self._send(reply, now)

    def _any_flag_cmd(self):
        # Any command with a bare FLAG reply builds an error frame; CG/PF are in every revision.
        return self.grammar.lookup("CG" if self.board == "drive" else "PF", self.board)

    # --- faults on the way out --------------------------------------------------------------------

    def _send(self, reply: bytes, now: float):
        if "lrc-wrong-bytes" in self.faults:
            reply = reply[:-1] + bytes([lrc(reply[:-2])])  # STX included, ETX left out
        if "num-mismatch" in self.faults and is_binary_reply(reply):
            n = ((reply[1] << 8) | reply[2]) + 2
            reply = binary_header(n) + reply[3:]
        if "stray-prefix" in self.faults:
            reply = b"\xff\x00" + reply
        at = now + (self.timeout + 0.05 if "late-answer" in self.faults else 0.0)
        if "split-answer" in self.faults and len(reply) >= 3:
            third = max(1, len(reply) // 3)
            pieces = [reply[:third], reply[third:2 * third], reply[2 * third:]]
            for i, p in enumerate(pieces):
                self._outbox.append((at + 0.08 * i, p))
        else:
            self._outbox.append((at, reply))

    # --- persistent state ---------------------------------------------------------------------------

    def _state_file(self) -> Path | None:
        return self.state_dir / f"{self.board}-parameters.json" if self.state_dir else None

    def load_parameters(self, table: str = "parameters") -> dict[int, int]:
        params = {i: p.default for i, p in self.profile.table(self.board, table).items()}
        f = self._state_file()
        if f and f.exists():
            try:
                if f.stat().st_size > STATE_MAX_BYTES:
                    raise ValueError(f"more than {STATE_MAX_BYTES} bytes")
                saved = STATE_FILE.check(untrusted_json.loads(f.read_text(encoding="utf-8")), "")
                params.update({int(k): v for k, v in saved.get(table, {}).items() if int(k) in params})
            except (ValueError, OSError) as exc:
                raise RuntimeError(f"{f}: unreadable saved parameters ({exc}); "
                                   f"move it aside to start from the profile's defaults") from None
        return params

    def save_parameters(self, tables: dict) -> None:
        f = self._state_file()
        if f is None:
            return
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_suffix(".tmp")
        tmp.write_text(json.dumps({t: {str(k): v for k, v in p.items()} for t, p in tables.items()},
                                  indent=1))
        tmp.replace(f)  # atomic: a crash never leaves half a file

    # --- events from outside (E-stop, bumpers, charging) ----------------------------------------------

    def event(self, name: str, *args: str) -> str:
        handler = getattr(self, "event_" + name.replace("-", "_"), None)
        if handler is None:
            raise ValueError(f"unknown event {name!r} for the {self.board} board; "
                             f"known: {', '.join(self.event_names())}")
        return handler(*args)

    def event_restart(self):
        """Power cycle: everything not saved to the state file is lost (PF/XD are what persist)."""
        self.__init__(now=self.now, **self._init_args)
        return "restarted"

    def event_names(self):
        return sorted(n[6:] for n in dir(self) if n.startswith("event_"))


def onoff(value: str) -> bool:
    if value not in ("on", "off", "1", "0"):
        raise ValueError(f"expected on or off, got {value!r}")
    return value in ("on", "1")
