"""Start, watch and restart the target under test, and say how it went away.

`check`, `fuzz`, `profile learn` and `record` all go through here, so a target is started,
probed, judged gone and restarted one way whoever asks (boofuzz's lesson: restart code that
differs between its users disagrees about what a dead target is).

    probe = Probe.for_board("tcp", revision, profile)
    with Supervisor("tcp", probe, target_cmd="./server --port {port}") as sup:
        address = sup.start()            # the program answers the probe, or StartError
        stream = open_stream(address)
        ...
        death = sup.diagnose(stream)     # None: it answers; else how it went away
        if death and not death.recovered and sup.restartable:
            address = sup.restart()      # a fresh start: open the stream again there

A target is either a program the harness starts (`target_cmd`: a host build of the firmware, a
simulator or an emulator; `{port}` in it becomes a free port on 127.0.0.1, or the program prints
its address, a pty path, HOST:PORT or a pyserial URL, as the first line of its stdout), or one
someone else started (`target`: a device, URL or HOST:PORT), which `restart_cmd` can restart (a
relay, `labgrid-client -p PLACE power cycle`, `uhubctl`). The program runs without a shell
(its words split as a shell would), in a session of its own, and ends with the harness: on
close, on exit, on SIGTERM, and by the kernel (PR_SET_PDEATHSIG) if the harness is killed.
Every wait is bounded: `start_timeout` for a start, `restart_wait` for a restart or a target
that may come back by itself (one that can be restarted gets SELF_RESET_S of it first).

How a target went away (`Death.how`), each decided from what was seen:
  crashed                 the program exited: its exit status or signal, and what it said as it
                          died (crash_report: a sanitizer's error and the first own frame)
  hung                    no answer on its link nor on a new one for `restart_wait`
  refused                 connections refused, or its port cannot be opened
  stopped-until-reopened  no answer on its link; a new connection (a reopened port) is answered
  rebooted                silent on every link, then back by itself in its power-on state, as
                          firmware is after a watchdog reset
"""
from __future__ import annotations

import atexit
import ctypes
import os
import shlex
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from .address import Address, AddressError, parse_target
from .crash_report import CrashReport, read_crash_report, report_excerpt
from .stall import doubt, judge_again, monitor
from .streams import Babbling, SerialStream, TcpStream, TransportError

HOWS = ("crashed", "hung", "refused", "stopped-until-reopened", "rebooted")
START_TIMEOUT_S = 10.0    # a program's start until its probe is answered
RESTART_WAIT_S = 10.0     # a restart (or a target's own reset) until its probe is answered
EXIT_GRACE_S = 1.0        # a dying program finishing its report (a sanitizer symbolizing)
# A target the harness can restart gets this long to come back by itself (a watchdog reset
# takes a second or two) before it is restarted; one it cannot restart gets all of restart_wait.
SELF_RESET_S = 3.0
TAIL_BYTES = 64 * 1024    # what is kept of each of a program's stdout and stderr
TAIL_LINES = 60           # what a report shows of it
POLL_S = 0.1
QUIET_S = 0.15            # silence that ends an answer that never completes (gaps inside one
                          # answer are shorter: 80 ms of split-answer, the 50 ms inter-byte limit)


class StartError(TransportError):
    """The target could not be started or restarted: what happened, with its last words."""


# --- what a target answers to ----------------------------------------------------------------

class Probe:
    """A harmless request every live target answers (spec.procedures' probe), how long an
    answer may take (a late one still says it is alive), and where the grammar has them, the
    signs of a board's power-on state (spec.procedures.POWER_ON)."""

    def __init__(self, board: str, request: bytes, timeout: float, grammar=None, code: str = ""):
        self.board, self.request, self.timeout, self.code = board, request, timeout, code
        self.grammar = grammar

    @classmethod
    def for_board(cls, board: str, revision: str | None = None, profile=None) -> "Probe":
        from tetra_conformance.spec import default_profile, serial_grammar
        from tetra_conformance.spec.procedures import probe_request
        from tetra_conformance.spec.tcp_module import tcp_grammar
        profile = profile or default_profile()
        revision = revision or profile.revision_for(board)
        grammar = tcp_grammar(revision) if board == "tcp" else serial_grammar(revision, profile)
        code, request = probe_request(grammar, board)
        return cls(board, request, max(0.3, 2 * profile.timeout_s(board)), grammar, code)

    def complete(self, data: bytes) -> bool:
        """A whole answer came back (a frame of any shape: what it says is for the cases)."""
        from tetra_conformance.spec import FramingError, StreamDecoder
        from tetra_conformance.spec.tcp_stream import split_messages
        if self.board == "tcp":
            return bool(split_messages(data, "response"))
        return any(not isinstance(e, FramingError) for e in StreamDecoder("reply").feed(data))

    @staticmethod
    def answered(data: bytes) -> bool:
        """It is there: something came back to the probe (silence is how a target that
        crashed, hung or resets looks; a wrong answer is a live target's, for the cases to
        judge, and one that never stops sending raises Babbling)."""
        return bool(data)

    def power_on(self, stream) -> tuple[bool | None, str]:
        """(True: reads as at power on | False: it does not | None: nothing to read, text)."""
        from tetra_conformance.spec import FramingError, StreamDecoder
        from tetra_conformance.spec.procedures import POWER_ON
        sign = POWER_ON.get(self.board)
        if sign is None or self.grammar is None:
            return None, ""
        code, expected = sign
        cmd = self.grammar.lookup(code, self.board)
        raw = ask(stream, self.grammar.encode_request(code, (), self.board), self.timeout,
                  self.complete)
        frames = [e for e in StreamDecoder("reply").feed(raw) if not isinstance(e, FramingError)]
        if not frames:
            return None, f"{code} got no answer"
        fields = self.grammar.decode(frames[0].raw, self.board, cmd.code).fields
        seen = ", ".join(f"{k} {fields.get(k)}" for k in expected)
        same = all(_close(fields.get(k), v) for k, v in expected.items())
        return same, f"{code} reads {seen}"


def _close(value, expected) -> bool:
    try:
        return abs(float(value) - float(expected)) < 1e-9
    except (TypeError, ValueError):
        return False


def ask(stream, request: bytes, timeout: float, complete, quiet: float = QUIET_S) -> bytes:
    """Write `request` and read until `complete(bytes)`, or `quiet` seconds of silence after
    something came (an answer whose framing is broken never completes), or `timeout`; what
    came back. A link that fails reads as silence (b""). Raises Babbling: the target sends
    without being asked (that is no death: the caller says so as it does for any case)."""
    try:
        stream.drain()
        stream.write(request)
    except (OSError, ValueError) as exc:
        if isinstance(exc, Babbling):
            raise
        return b""
    got = b""
    t0 = last = time.monotonic()
    deadline = t0 + timeout
    try:
        while not complete(got):
            now = time.monotonic()
            left = min(deadline, last + quiet) - now if got else deadline - now
            if left <= 0 or stream.closed:
                break
            piece = stream.read(min(left, 0.05))
            if piece:
                got, last = got + piece, time.monotonic()
                stream.count_answer(len(got), last - t0, got)
    except Babbling:
        raise
    except (OSError, ValueError):
        pass
    return got


# --- how it went away ------------------------------------------------------------------------

@dataclass
class Death:
    how: str                       # one of HOWS
    text: str                      # one line for people: "crashed: SIGSEGV; AddressSanitizer: ..."
    recovered: bool = False        # answers again without a restart (reopened, back by itself)
    exit_status: int | None = None
    signal: str | None = None
    report: CrashReport | None = None
    stderr_tail: str = ""
    stdout_tail: str = ""
    restarted: bool = False        # the harness started it again afterwards
    case: str | None = None        # the case (check) or input (fuzz) during which it happened
    silent_s: float | None = None  # rebooted / hung: how long nothing answered

    @property
    def site(self) -> str:
        """What tells one defect from another: the crash site the report names, else how the
        target went away (and its signal or exit status)."""
        if self.report is not None and (self.report.file or self.report.kind):
            return self.report.site
        if self.how == "crashed":
            return f"crashed: {self.signal or f'exit status {self.exit_status}'}"
        return self.how

    def to_json(self) -> dict:
        return {"case": self.case, "how": self.how, "text": self.text, "site": self.site,
                "report": self.report.to_json() if self.report else None,
                "exit_status": self.exit_status, "signal": self.signal,
                "recovered": self.recovered, "restarted": self.restarted,
                "silent_s": None if self.silent_s is None else round(self.silent_s, 2),
                "stderr_tail": self.stderr_tail, "stdout_tail": self.stdout_tail}


# --- a program we started --------------------------------------------------------------------

class _Tail:
    """The last TAIL_BYTES of a stream, by line."""

    def __init__(self):
        self.lines: deque = deque()
        self.size = 0
        self.first = threading.Event()
        self.first_line: str | None = None

    def add(self, line: bytes):
        text = line.decode("utf-8", "replace").rstrip("\r\n")
        if self.first_line is None:
            self.first_line = text
            self.first.set()
        self.lines.append(text)
        self.size += len(text) + 1
        while self.size > TAIL_BYTES and len(self.lines) > 1:
            self.size -= len(self.lines.popleft()) + 1

    def text(self, lines: int | None = None) -> str:
        kept = list(self.lines)
        return "\n".join(kept[-lines:] if lines else kept)


_LIBC = ctypes.CDLL(None, use_errno=True) if os.name == "posix" else None
_PR_SET_PDEATHSIG = 1
_LIVE: set = set()
_SIGTERM_BEFORE = None


def _die_with_parent(parent=os.getpid()):
    """In the child, before exec: the kernel sends it SIGKILL when the harness dies."""
    try:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    except (AttributeError, OSError):
        pass
    if os.getppid() != parent:   # the harness died before the prctl took effect
        os._exit(1)


def _on_sigterm(signum, frame):
    raise SystemExit(128 + signum)   # the `finally`s close every program we started


class _Program:
    def __init__(self, argv: list[str]):
        self.argv = argv
        self.out, self.err = _Tail(), _Tail()
        try:
            self.proc = subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                start_new_session=True,
                preexec_fn=(lambda p=os.getpid(): _die_with_parent(p)) if _LIBC is not None else None)
        except OSError as exc:
            raise StartError(f"cannot run {shlex.join(argv)}: {exc.strerror or exc}") from None
        self.readers = [threading.Thread(target=self._read, args=(pipe, tail), daemon=True,
                                         name=f"target-{name}")
                        for pipe, tail, name in ((self.proc.stdout, self.out, "stdout"),
                                                 (self.proc.stderr, self.err, "stderr"))]
        for t in self.readers:
            t.start()
        _LIVE.add(self)
        _watch_sigterm()

    @staticmethod
    def _read(pipe, tail):
        try:
            for line in iter(pipe.readline, b""):
                tail.add(line)
        except (OSError, ValueError):
            pass

    def exited(self) -> int | None:
        return self.proc.poll()

    def wait_exit(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(max(0.0, timeout))
        except subprocess.TimeoutExpired:
            return None

    def finish_reading(self, timeout: float = 2.0):
        deadline = time.monotonic() + timeout
        for t in self.readers:
            t.join(max(0.0, deadline - time.monotonic()))

    def stop(self, grace: float = 2.0):
        """SIGTERM to its session (the program and what it started), SIGKILL after `grace`."""
        if self.proc.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(self.proc.pid, sig)
                except (ProcessLookupError, PermissionError):
                    break
                if self.wait_exit(grace) is not None:
                    break
        self.wait_exit(grace)
        self.finish_reading(0.5)
        for pipe in (self.proc.stdout, self.proc.stderr):
            try:
                pipe.close()
            except OSError:
                pass
        _LIVE.discard(self)
        _unwatch_sigterm()

    def death(self) -> Death:
        """The program has exited: how, and what it said."""
        self.finish_reading()
        rc = self.proc.returncode
        sig = None
        if rc is not None and rc < 0:
            try:
                sig = signal.Signals(-rc).name
            except ValueError:
                sig = f"signal {-rc}"
        err = self.err.text()
        report = read_crash_report(err) or read_crash_report(self.out.text())
        how = sig or f"exit status {rc}"
        text = f"crashed: {how}" + (f"; {report}" if report else _last_words(err))
        return Death("crashed", text, exit_status=None if sig else rc, signal=sig, report=report,
                     stderr_tail=report_excerpt(err, TAIL_LINES), stdout_tail=self.out.text(TAIL_LINES))


def _last_words(err: str) -> str:
    lines = [line.strip() for line in err.splitlines() if line.strip()]
    return f"; last words on stderr: {lines[-1][:200]}" if lines else ""


def _watch_sigterm():
    """While a program of ours runs, SIGTERM unwinds the harness (so it stops them) instead of
    ending it where it stands. Only from the main thread, only over the default handler."""
    global _SIGTERM_BEFORE
    if _SIGTERM_BEFORE is not None or threading.current_thread() is not threading.main_thread():
        return
    try:
        if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            signal.signal(signal.SIGTERM, _on_sigterm)
            _SIGTERM_BEFORE = signal.SIG_DFL
    except ValueError:
        pass


def _unwatch_sigterm():
    global _SIGTERM_BEFORE
    if _LIVE or _SIGTERM_BEFORE is None or threading.current_thread() is not threading.main_thread():
        return
    try:
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, _SIGTERM_BEFORE)
    except ValueError:
        pass
    _SIGTERM_BEFORE = None


@atexit.register
def _stop_all():
    for p in list(_LIVE):
        p.stop(grace=1.0)


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def command_words(cmd) -> list[str]:
    """A command line as its words (split as a shell would; a list is taken as it is)."""
    if isinstance(cmd, (list, tuple)):
        return [str(w) for w in cmd]
    try:
        words = shlex.split(cmd)
    except ValueError as exc:
        raise StartError(f"cannot read the command {cmd!r}: {exc}") from None
    if not words:
        raise StartError("the command is empty")
    return words


def address_from_line(line: str, board: str) -> Address:
    """The address a program printed: its line's last word (`listening on 127.0.0.1:5100`,
    `/dev/pts/7`, `socket://127.0.0.1:7000`)."""
    words = line.split()
    if not words:
        raise AddressError("its first line of output is empty")
    word = words[-1]
    if board == "tcp":
        word = word.removeprefix("tcp://").rstrip("/")
    return parse_target(word, board)


# --- the supervisor ----------------------------------------------------------------------------

@dataclass(frozen=True)
class Lifecycle:
    """What the user said about starting and restarting the target (the commands' options
    --target-cmd, --restart-cmd, --start-timeout, --restart-wait)."""
    target_cmd: object = None
    restart_cmd: object = None
    start_timeout: float = START_TIMEOUT_S
    restart_wait: float = RESTART_WAIT_S

    def supervisor(self, board, probe, target=None, target_cmd=None) -> "Supervisor":
        """A supervisor of `target` (an address someone else serves) or of the program
        `target_cmd` (default: the user's --target-cmd)."""
        cmd = target_cmd if target_cmd is not None else self.target_cmd
        return Supervisor(board, probe, target=None if cmd is not None else target, target_cmd=cmd,
                          restart_cmd=None if cmd is not None else self.restart_cmd,
                          start_timeout=self.start_timeout, restart_wait=self.restart_wait)


@dataclass
class Supervisor:
    board: str
    probe: Probe
    target: str | None = None          # an address someone else serves (with target_cmd: None)
    target_cmd: object = None           # str or list: the program to start
    restart_cmd: object = None          # str or list: restarts a target someone else serves
    start_timeout: float = START_TIMEOUT_S
    restart_wait: float = RESTART_WAIT_S
    address: Address | None = None
    program: _Program | None = field(default=None, repr=False)
    starts: int = 0

    def __post_init__(self):
        if self.target_cmd is not None and self.restart_cmd is not None:
            raise StartError("--restart-cmd restarts a target the harness does not start; with "
                             "--target-cmd the harness starts the program again itself")
        if self.target_cmd is None and self.target is None:
            raise StartError("no target: give a target or a command that starts one")

    @property
    def restartable(self) -> bool:
        return self.target_cmd is not None or self.restart_cmd is not None

    @property
    def what(self) -> str:
        """How the target is named in messages: the module, the board."""
        return "the module" if self.board == "tcp" else "the board"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- starting ------------------------------------------------------------------------------

    def start(self) -> Address:
        """Start the program (bounded by start_timeout) and wait until it answers the probe;
        a target someone else serves is only named (its caller opens it)."""
        if self.target_cmd is None:
            self.address = parse_target(self.target, self.board)
            return self.address
        return self._launch()

    def _launch(self) -> Address:
        words = command_words(self.target_cmd)
        port = free_port() if any("{port}" in w for w in words) else None
        argv = [w.replace("{port}", str(port)) for w in words] if port else words
        deadline = time.monotonic() + self.start_timeout
        self.program = prog = _Program(argv)
        self.starts += 1
        shown = shlex.join(argv)
        if port is not None:
            self.address = (Address("tcp", f"127.0.0.1:{port}", "127.0.0.1", port) if self.board == "tcp"
                            else Address("serial", f"socket://127.0.0.1:{port}"))
        else:
            while not prog.out.first.wait(POLL_S):
                if prog.exited() is not None:
                    raise StartError(self._exit_words(prog, f"`{shown}` exited before printing its address"))
                if time.monotonic() > deadline:
                    prog.stop()
                    raise StartError(f"`{shown}` printed no address on its first line within "
                                     f"{self.start_timeout:g} s (give {{port}} in the command, or "
                                     f"print a pty path, HOST:PORT or a pyserial URL first)")
            try:
                self.address = address_from_line(prog.out.first_line, self.board)
            except AddressError as exc:
                prog.stop()
                raise StartError(f"`{shown}`: its first line {prog.out.first_line[:80]!r} names no "
                                 f"address: {exc}") from None
        while True:
            if prog.exited() is not None:
                raise StartError(self._exit_words(prog, f"`{shown}` exited while starting"))
            if self._answers_at(self.address, deadline):
                return self.address
            if time.monotonic() > deadline:
                prog.stop()
                raise StartError(f"`{shown}` did not answer {self.probe.code} at {self.address.text} "
                                 f"within {self.start_timeout:g} s of starting"
                                 + _last_words(prog.err.text()))
            time.sleep(POLL_S)

    def _exit_words(self, prog, what) -> str:
        d = prog.death()
        return f"{what} ({d.signal or f'exit status {d.exit_status}'})" + \
            (f": {d.report}" if d.report else _last_words(prog.err.text()))

    def _open(self, address: Address, connect_timeout: float = 3.0):
        if address.kind == "tcp":
            return TcpStream(address.host, address.port, connect_timeout=connect_timeout)
        return SerialStream(address.url)

    def _answers_at(self, address, deadline) -> bool:
        """One try: open the address, probe, close. (A target that babbles is there: the
        caller's first exchange says it babbles.)"""
        try:
            stream = self._open(address, max(0.2, min(3.0, deadline - time.monotonic())))
        except TransportError:
            return False
        try:
            return self._answers(stream)
        except Babbling:
            return True
        finally:
            try:
                stream.close()
            except OSError:
                pass

    def _answers(self, stream) -> bool:
        """The probe is answered on `stream`. A silence that a stall of this host could explain
        (the harness, or a target sharing its CPUs, kept from running: transport/stall.py) is
        asked again, at most stall.AGAIN more times, before it counts: a busy host makes no
        death, nor a "stopped until reopened"."""
        watch = monitor()

        def attempt():   # (ask takes no last look past its deadline: a stall of ours counts
            m0 = watch.mark()   # for a target anywhere)
            got = ask(stream, self.probe.request, self.probe.timeout, self.probe.complete)
            m1 = watch.mark()
            return got, m1.t - m0.t, watch.between(m0, m1).total

        def in_doubt(tried):
            got, waited, stall = tried
            return 0.0 if self.probe.answered(got) or stream.closed else \
                doubt(stall, silence=(waited, self.probe.timeout))
        (got, _, _), _, _ = judge_again(attempt, in_doubt)
        return self.probe.answered(got)

    # --- watching ------------------------------------------------------------------------------

    def exited(self) -> bool:
        """The program we started has exited (cheap: ask after every case)."""
        return self.program is not None and self.program.exited() is not None

    def diagnose(self, stream) -> Death | None:
        """Is the target still there? Probe it on `stream` (the caller's link); if nothing
        answers, find out how it went away. `stream` is reopened where that is what brings it
        back (then `recovered`). None: it answers on its link. Raises Babbling where the
        target sends without being asked."""
        prog = self.program
        if prog is not None and prog.exited() is not None:
            return prog.death()
        t0 = time.monotonic()
        if not stream.closed and self._answers(stream):
            return None
        if prog is not None and prog.wait_exit(EXIT_GRACE_S) is not None:
            return prog.death()
        link = "its connection" if self.board == "tcp" else "its port"
        again = "a new connection" if self.board == "tcp" else "the port reopened"
        refused = None
        try:
            stream.reopen()
        except TransportError as exc:
            refused = str(exc)
        else:
            if self._answers(stream):
                until = "reconnected" if self.board == "tcp" else "its port was reopened"
                return Death("stopped-until-reopened",
                             f"stopped answering until {until}: {self.probe.code} got no answer "
                             f"on {link}; {again} is answered", recovered=True)
        # silent everywhere: it died, it is coming back by itself, or it hangs
        patience = min(self.restart_wait, SELF_RESET_S) if self.restartable else self.restart_wait
        deadline = time.monotonic() + patience
        while time.monotonic() < deadline:
            if prog is not None and prog.exited() is not None:
                return prog.death()
            time.sleep(POLL_S)
            if refused is not None or stream.closed:
                try:
                    stream.reopen()
                    refused = None
                except TransportError as exc:
                    refused = str(exc)
                    continue
            if self._answers(stream):
                return self._came_back(stream, time.monotonic() - t0)
        if prog is not None and prog.exited() is not None:
            return prog.death()
        tails = dict(stderr_tail=prog.err.text(TAIL_LINES), stdout_tail=prog.out.text(TAIL_LINES)) \
            if prog is not None else {}
        if refused is not None:
            why = refused.rsplit(": ", 1)[-1]   # the system's words: Connection refused, ...
            what = "new connections are refused" if self.board == "tcp" else "its port cannot be opened"
            return Death("refused", f"refused: {what} ({why}) for {patience:g} s"
                         + (" while its program still runs" if prog is not None else ""), **tails)
        alive = "its program is alive but " if prog is not None else ""
        return Death("hung", f"hung: {alive}{self.probe.code} gets no answer on {link} nor on "
                     f"{again} for {patience:g} s", silent_s=time.monotonic() - t0, **tails)

    def _came_back(self, stream, silent) -> Death:
        """Silent on every link, then answering by itself: reset, or only stalled?"""
        reset, evidence = self.probe.power_on(stream)
        back = f"silent for {silent:.1f} s, then answered again by itself"
        if reset is False:
            return Death("hung", f"hung: {back}, not reset ({evidence})", recovered=True,
                         silent_s=silent)
        state = (f"in its power-on state ({evidence})" if reset else
                 f"({evidence}: its state was not read)" if evidence else
                 "(this board has no power-on state to read)")
        return Death("rebooted", f"rebooted: {back} {state}", recovered=True, silent_s=silent)

    # --- restarting ----------------------------------------------------------------------------

    def cannot_restart(self) -> str:
        return "give --target-cmd or --restart-cmd"

    def restart(self) -> Address:
        """A fresh start: the program started again (at a new free port), or --restart-cmd run
        and the probe answered within restart_wait. Raises StartError."""
        if self.target_cmd is not None:
            if self.program is not None:
                self.program.stop()
            return self._launch()
        if self.restart_cmd is None:
            raise StartError(f"{self.what} cannot be restarted: {self.cannot_restart()}")
        words = command_words(self.restart_cmd)
        # its output to a file, not a pipe: what it starts in the background (a server) would
        # hold a pipe open, and reading to its end would wait for that to end
        with tempfile.TemporaryFile() as err:
            try:
                done = subprocess.run(words, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=err, timeout=self.restart_wait, start_new_session=True)
            except subprocess.TimeoutExpired:
                raise StartError(f"--restart-cmd `{shlex.join(words)}` did not end within "
                                 f"{self.restart_wait:g} s") from None
            except OSError as exc:
                raise StartError(f"cannot run --restart-cmd `{shlex.join(words)}`: "
                                 f"{exc.strerror or exc}") from None
            err.seek(0)
            said = err.read(TAIL_BYTES).decode("utf-8", "replace")
        if done.returncode != 0:
            raise StartError(f"--restart-cmd `{shlex.join(words)}` failed (exit status "
                             f"{done.returncode})" + _last_words(said))
        self.starts += 1
        deadline = time.monotonic() + self.restart_wait
        while time.monotonic() < deadline:
            if self._answers_at(self.address, deadline):
                return self.address
            time.sleep(POLL_S)
        raise StartError(f"{self.what} did not answer {self.probe.code} within {self.restart_wait:g} s "
                         f"of --restart-cmd `{shlex.join(words)}`")

    def close(self):
        if self.program is not None:
            self.program.stop()
            self.program = None
