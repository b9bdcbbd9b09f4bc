"""Checks a campaign runs once at its end: invariants that need time rather than inputs (the
drive board's communication watchdog), and leaving the wheels stopped."""
from __future__ import annotations

from tetra_conformance.spec import FramingError
from tetra_conformance.spec.grammar import GrammarError

from tetra_conformance.spec.procedures import MOTION_READY, safe_stop, setup_steps

from tetra_conformance.spec.rules import Rule
from tetra_conformance.spec.tcp_stream import split_messages

from .inputs import FuzzInput
from .oracle import Problem


def _ask(target, oracle, code, values=()):
    g, board = oracle.g, oracle.board
    inp = FuzzInput("probe", ((g.encode_request(code, values, board), 0.0),), code)
    exps = oracle.expectations(inp)
    pieces = target.exchange(inp.chunks, oracle.listen) if target.simulated else \
        target.exchange(inp.chunks, oracle.listen, oracle.done(exps))
    raw = b"".join(d for _, d in pieces)
    e = exps[0] if exps else None
    ev = oracle._next_frame(raw, 0, e) if e is not None else None
    if ev is None or isinstance(ev, FramingError):
        return None
    try:
        return g.decode(ev.raw, board, code)
    except GrammarError:
        return None


def stop_wheels(target, oracle):
    for code, vals in safe_stop(oracle.board):
        _ask(target, oracle, code, vals)
    return []


def watchdog(target, oracle, allow_writes=False):
    """§5: with no command for parameter 30 milliseconds, the board stops the wheels."""
    d = _ask(target, oracle, "XL", (30,))
    if d is None or "value" not in d.fields:
        return [Problem("state", "XL 30 (the watchdog parameter) got no clean answer")]
    found = d.fields["value"]
    wd = found / 1000
    if not 0.05 <= wd <= 3.0:
        if not allow_writes:
            return []  # disabled or too long to wait for in a campaign
        # the campaign's own XB writes moved it: check at the profile's default, then put it back
        default = oracle.g.profile.table("drive", "parameters")[30].default
        _ask(target, oracle, "XB", (30, default))
        try:
            return watchdog(target, oracle)
        finally:
            _ask(target, oracle, "XB", (30, found))
    for code, vals in setup_steps(MOTION_READY) + [("BE", (50, 50))]:
        _ask(target, oracle, code, vals)
    target.wait(wd + 0.3)
    a = _ask(target, oracle, "AC0")
    target.wait(0.2)
    b = _ask(target, oracle, "AC0")
    stop_wheels(target, oracle)
    if a is None or b is None:
        return [Problem("state", "AC0 got no clean answer during the watchdog check")]
    if a.fields != b.fields:
        return [Problem("state", f"the wheels still turn {wd + 0.3:.1f} s after the last command "
                                 f"(watchdog: parameter 30 = {wd * 1e3:.0f} ms): encoders "
                                 f"{a.fields} -> {b.fields}")]
    return []


def connections(target, oracle):
    """§8: 1,200 connections opened and closed one after another (a server that never closes
    its sockets dies near 1,000), then a new client must be answered within the timeout."""
    from .campaign import CHURN
    return new_connection(target, oracle, CHURN)[0]


def new_connection(target, oracle, n):
    """Open and close `n` connections, then a new client's probe must be answered within the
    timeout of its connect (listened for oracle.listen: an answer after the timeout is late).
    -> (problems, what came back)."""
    got, refused = target.connections(n, oracle.probe, oracle.listen)
    first = getattr(target, "first_answer", None)
    head = f"after {n} connection(s) opened and closed one after another, a new connection: "
    if refused or not split_messages(got, "response"):
        what = refused or (f"no answer to the probe within {oracle.timeout * 1e3:.0f} ms of connecting"
                           + (f" (got {got[:40]!r})" if got else ""))
        return [Problem(Rule.NO_ANSWER, head + what, "new connection")], got
    if first is not None and first > oracle.timeout:
        return [Problem(Rule.LATE_ANSWER, head + f"the probe's answer came {first * 1e3:.0f} ms after "
                        f"connecting, the profile allows {oracle.timeout * 1e3:.0f} ms", "new connection",
                        measured=(first, oracle.timeout))], got
    return [], got


def end_checks(board, allow_motion, allow_writes=False):
    if board == "tcp":
        return (connections,)
    if board != "drive":
        return ()
    if not allow_motion:
        return (stop_wheels,)

    def watchdog_check(target, oracle):
        return watchdog(target, oracle, allow_writes)
    watchdog_check.__name__ = "watchdog"
    return (watchdog_check, stop_wheels)
