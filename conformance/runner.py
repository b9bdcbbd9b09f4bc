"""Run the conformance cases of one board against one target, and leave the device as found.

Targets: `reference` (our own board on a pty, or our TCP module on a local port, started here),
a serial device or pyserial URL (/dev/ttyUSB0, rfc2217://h:p, socket://h:p), or HOST:PORT for
the TCP module. The run restores what the cases changed (wheels stopped, servo off, outputs,
regulators and parameters as found) in a `finally`, so also on Ctrl-C.
"""
from __future__ import annotations

import gc
import tempfile
import time
from contextlib import contextmanager

from tetra_conformance.spec import serial_grammar
from tetra_conformance.spec.procedures import PARAM_TABLES, probe_request, saved_from, snapshot_plan
from tetra_conformance.spec.rules import Rule
from tetra_conformance.spec.tcp_module import tcp_grammar
from tetra_conformance.transport import AddressError, parse_target
from tetra_conformance.transport.stall import judge_again, judged_again_text, monitor
from tetra_conformance.transport.supervisor import Lifecycle, Probe, StartError, ask

from .case import FAIL, NONSTRICT, PASS, SKIPPED, CaseFailed, CaseSkipped, Result
from .cases_serial import serial_cases
from .cases_tcp import TcpContext, tcp_cases
from .context import Context
from .links import Babbling, LinkError, SerialLink, TcpLink
from .reference_impl.command import reference_command
from .reference_impl.faults import ending_the_process
from .reference_impl.serial_server import start_pty_board
from .reference_impl.tcp_server import start_tcp_thread


class TargetError(Exception):
    pass


def cases_for(board, profile, revision):
    if board == "tcp":
        return tcp_cases(tcp_grammar(revision), profile)
    return serial_cases(board, serial_grammar(revision, profile), profile)


@contextmanager
def open_target(board, target, profile, revision, faults=(), line_rate=False, served_profile=None,
                lifecycle=None):
    """Yields (context, reference server or None); the context's `supervisor` watches the
    target (and restarts it where it can). `served_profile`: the profile our reference board is
    served with, where it is not the one the cases judge by (`--reference-profile`)."""
    life = lifecycle or Lifecycle()
    is_ref = life.target_cmd is None and target in (None, "reference")
    if faults and not is_ref:
        raise TargetError("--fault applies to the reference target only")
    if served_profile is not None and not is_ref:
        raise TargetError("--reference-profile applies to the reference target only")
    probe = Probe.for_board(board, revision, profile)
    with tempfile.TemporaryDirectory(prefix="tetra-ref-") as state:
        server = stop = sup = None
        try:
            target_cmd = life.target_cmd
            served_rev = served_profile.revision_for(board) if served_profile else revision
            if is_ref and board == "tcp" and ending_the_process(faults):
                # a fault that ends the module's process: served as a program of its own, which
                # the supervisor starts, watches and starts again like any vendor build
                target_cmd = reference_command("tcp", served_profile or profile, served_rev, faults,
                                               state)
            if target_cmd is not None:
                sup = life.supervisor(board, probe, target_cmd=target_cmd)
                address = sup.start()
                if is_ref:
                    server = sup   # our own module: a reference for the cases (late answers
                                   # from a shared CPU are run again; SLAM and KILL are safe)
            elif board == "tcp" and is_ref:
                server, (host, port), stop = start_tcp_thread(
                    revision=served_rev, state_dir=state, faults=faults, quiet=True)
                address = parse_target(f"{host}:{port}", board)
            elif is_ref:
                server = start_pty_board(board, profile=served_profile or profile, faults=faults,
                                         state_dir=state, revision=revision, line_rate=line_rate)
                address = parse_target(server.path, board)
            else:
                address = parse_target(target, board)
            if sup is None:
                sup = life.supervisor(board, probe, target=address.text)
                sup.start()
            if board == "tcp":
                link = TcpLink(address.host, int(address.port))
                ctx = TcpContext(link, tcp_grammar(revision), profile, server)
            else:
                link = SerialLink(address.url)
                ctx = Context(board, link, serial_grammar(revision, profile), profile, server)
        except (LinkError, AddressError, StartError) as exc:
            if sup is not None:
                sup.close()
            if stop:
                stop()
            raise TargetError(str(exc)) from None
        ctx.supervisor = sup
        # (our module as a program of its own is watched as the owner of its port: links.py)
        served_thread = getattr(getattr(server, "thread", None), "native_id", None)
        if is_ref:
            # The reference device shares this process: keep the collector's full sweeps over
            # everything already loaded out of its response times, and count the time its
            # thread waits for a CPU as the host's stall, not its own (transport/stall.py).
            gc.collect()
            gc.freeze()
            if served_thread is not None:
                monitor().watch_thread(served_thread)
            _warm_up(ctx)
        try:
            yield ctx, server
        finally:
            try:
                link.close()
            finally:
                if served_thread is not None:
                    monitor().forget_thread(served_thread)
                sup.close()
                if stop:
                    stop()
                elif server is not None and hasattr(server, "shutdown"):
                    server.shutdown()


def _warm_up(ctx):
    """One unrecorded exchange with a freshly started reference target, so that its thread's
    start-up is not counted against the first case's response time."""
    board = "tcp" if ctx.__class__ is TcpContext else ctx.board
    ctx.link.exchange(probe_request(ctx.grammar, board)[1], 2.0)
    ctx.link.log.clear()
    ctx.link.bytes_sent = ctx.link.bytes_received = 0


def _snapshot(ctx):
    """What the cases may change, read before they run (serial boards): every setter's
    read-back (spec.procedures, from the grammar's ReadBack) and the power board's parameters."""
    snap = {"saved": [], "params": None}
    try:
        for cmd, reader, values, key in snapshot_plan(ctx.grammar, ctx.board, ctx.profile):
            d = ctx.ask(reader, values)[0]
            snap["saved"].append(saved_from(cmd, key, d.fields))
        tables = PARAM_TABLES.get(ctx.board)
        if tables:
            snap["params"] = list(ctx.ask(tables[0])[0].values)
    except (CaseFailed, OSError, KeyError):
        pass
    return snap


def _restore(ctx, snap, warnings=None):
    """Put back what the cases changed. A restore the device refuses or does not answer is
    added to `warnings` (the report shows it): the device may not be as it was found."""
    notes = []
    warnings = [] if warnings is None else warnings

    def put(code, vals=()):
        ex = ctx.link.exchange(ctx.frame(code, vals), ctx.wait)
        ex.command = code
        frames, _ = ctx.replies(ex, code)
        ok = ctx.grammar.lookup(code, ctx.board).reply.ok
        what = f"restore {code}{';'.join(map(str, vals))}"
        if not frames:
            warnings.append(f"{what} got no answer: the device may not be as it was found")
        elif frames[-1].flag != ok:
            flag = frames[-1].flag
            warnings.append(f"{what} was refused ({'0x%02X' % flag if flag is not None else frames[-1].kind}): "
                            f"the device may not be as it was found")

    with ctx.step("restore"):
        ctx.stop_motion()
        if not snap:
            return notes
        try:
            for s in snap["saved"]:
                if s.reader_values:  # keyed (XB -> XL): put back only what changed, and say so
                    d = ctx.ask(s.reader, s.reader_values)[0]
                    if ctx.grammar.lookup(s.setter, ctx.board).read_back.shown(d.fields) == s.shown:
                        continue
                    notes.append(f"parameter {s.reader_values[0]} restored")
                put(s.setter, s.values)
            tables = PARAM_TABLES.get(ctx.board)
            if tables and snap["params"] is not None:
                reader, writer, save = tables
                now = list(ctx.ask(reader)[0].values)
                changed = [i for i, (a, b) in enumerate(zip(snap["params"], now)) if a != b]
                for i in changed:
                    put(writer, (i, snap["params"][i]))
                if changed:
                    put(save)
                    notes.append(f"parameters {changed} restored")
        except (CaseFailed, OSError):
            notes.append("could not read back every value to restore")
            warnings.append("could not read back every value to restore")
    return notes


def run_cases(ctx, cases, server, revision, no_motion=False, progress=None, restore_log=None):
    """restore_log: a dict that receives the run's final restore (`warnings`, `frames`)."""
    results = []
    snap = _snapshot(ctx) if ctx.__class__ is Context else {}
    ctx.gone = ctx.babbling = None
    try:
        for case in cases:
            if progress:
                progress(case, None)
            r = run_case(ctx, case, server, revision, no_motion)
            results.append(r)
            if progress:
                progress(case, r)
    finally:
        mark, warnings = ctx.link.mark(), []
        if ctx.gone is None:
            restore_notes = _restore(ctx, snap, warnings) if ctx.__class__ is Context else (ctx.stop_motion() or [])
        else:
            restore_notes = []
            warnings.append(f"nothing restored: {ctx.gone.removeprefix('not run: ')}")
        if restore_log is not None:
            restore_log["warnings"] = warnings
            restore_log["frames"] = ctx.link.log[mark:]
    return results, restore_notes


def run_case(ctx, case, server, revision, no_motion=False):
    """One case, as every runner runs it (run_cases, the pytest plugin). Afterwards the
    supervisor asks whether the target is still there: a case during which it died fails with
    the death as its cause (`Result.death`); the target is restarted where that can be done,
    else `ctx.gone` says why no later case can run (they are skipped with it)."""
    gone = getattr(ctx, "gone", None) or getattr(ctx, "babbling", None)
    if gone:   # (a babbling target: every case would wait out the drain bound)
        return Result(case, SKIPPED, gone)
    sup = getattr(ctx, "supervisor", None)
    # a failure a stall of this host could explain is judged again (a program that exited
    # meanwhile is not: its death is the verdict, asked below)
    r = _judged_on_sound_evidence(_run_one(ctx, case, server, revision, no_motion),
                                  lambda: _run_one(ctx, case, server, revision, no_motion),
                                  lambda: sup is not None and sup.exited())
    # Asked after a case that failed, or that met silence somewhere (a case that expects none
    # passes while a board resets), or whose program exited: a target that answered every
    # request of a case that passed was there at its end.
    if not r.babbling and sup is not None and (
            r.verdict in (FAIL, NONSTRICT) or any(not e.received for e in r.exchanges)
            or sup.exited()):
        death = _watch(ctx, sup, r)
        if death is not None:
            r = _died(r, death)
            ctx.gone = _after_death(ctx, sup, death)
    if r.babbling:
        ctx.babbling = f"not run: {r.detail}"
    return r


def _watch(ctx, sup, r):
    """Is the target still there after this case? -> its Death, or None."""
    failed = r.verdict in (FAIL, NONSTRICT)
    stream = ctx.link.stream
    if not failed and stream.closed and not sup.exited():
        try:   # a case that passed may have been answered by a closed connection (BIG-001)
            ctx.link.reconnect()
        except OSError:
            pass
        stream = ctx.link.stream
    try:
        death = sup.diagnose(stream)
    except Babbling as exc:   # no death: it sends without being asked (a MUST of §1)
        r.babbling, r.verdict, r.detail = True, FAIL, str(exc)
        r.failure = _where(CaseFailed(str(exc), Rule.BABBLING), r.exchanges)
        return None
    if death is None and getattr(ctx, "unreachable", None):
        ctx.unreachable = None   # it answers on its link: the next case may ask it
    return death


def _died(r, death):
    """The case during which the target died fails with the death as its cause."""
    death.case = r.case.id
    saw = r.detail if r.detail and r.detail != "ok" else ""
    log = r.exchanges
    index = max((i for i, e in enumerate(log) if e.step != "restore"), default=len(log) - 1) if log else None
    failure = {"rule": Rule.TARGET_STOPPED, "step": (r.failure or {}).get("step") or "test",
               "command": (r.failure or {}).get("command") or (log[index].command if log else None),
               "frame": index, "expected": None, "death": death.site, "death_text": death.text,
               "crash_report": death.report is not None,
               **({"cause": r.failure["cause"]} if (r.failure or {}).get("cause") else {})}
    return Result(r.case, FAIL, death.text + (f" (the case saw: {saw})" if saw else ""), log,
                  r.seconds, failure, death=death)


def _after_death(ctx, sup, death):
    """Restart a target that did not come back; -> why later cases cannot run, or None."""
    if death.recovered:
        if hasattr(ctx, "unreachable"):
            ctx.unreachable = None
        return None
    what = sup.what
    how = {"crashed": "crashed", "hung": "hung", "refused": "refused connections"}.get(death.how, death.how)
    if not sup.restartable:
        return (f"not run: {what} {how} at {death.case} and cannot be restarted: "
                f"{sup.cannot_restart()}")
    try:
        address = sup.restart()
        ctx.link.reattach(address)
        # its first answer may take long (a slow accept, a warming cache): not a case's
        ask(ctx.link.stream, sup.probe.request, sup.start_timeout, sup.probe.complete)
    except Babbling:
        pass   # (the next case says so)
    except (StartError, LinkError) as exc:
        return f"not run: {what} {how} at {death.case} and could not be restarted: {exc}"
    death.restarted = True
    if hasattr(ctx, "unreachable"):
        ctx.unreachable = None
    return None


def device_label(ctx):
    """What the device says it is: the power board's VR (firmware version), where the profile
    has the extension commands; None otherwise."""
    if getattr(ctx, "board", None) != "power" or not ctx.profile.get("power", "extensions", False):
        return None
    try:
        d, _ = ctx.ask("VR")
    except (CaseFailed, OSError, KeyError):
        return None
    finally:
        del ctx.link.log[-1:]
    return "VR " + ".".join(str(v) for v in d.values)


def _judged_on_sound_evidence(first, run_again, settled_anyway=lambda: False):
    """A failure that a stall of this host could explain (a late answer, a silence, an answer
    in pieces while the harness, or our board beside it, could not run: transport/stall.py) is
    no verdict on the target: the case runs again, at most AGAIN more times, and the result
    says so. A target late again with the host quiet still fails; a case in doubt every time
    is not judged (skipped, with the stalls). `settled_anyway()`: the result stands as it is
    (the target's program exited)."""
    tries = [first]
    r, stalls, settled = judge_again(lambda: tries.pop() if tries else run_again(),
                                     lambda r: 0.0 if settled_anyway() else _in_doubt(r))
    if not stalls:
        return r
    r.judged_again = [round(s * 1e3, 1) for s in stalls]
    if not settled:
        return Result(r.case, SKIPPED, f"not judged: the host stalled on every try "
                      f"({', '.join(f'{s * 1e3:.0f} ms' for s in stalls)} while waiting); last try: "
                      f"{r.detail}", r.exchanges, r.seconds, None, judged_again=r.judged_again,
                      not_judged=True)
    r.detail += f" ({judged_again_text(stalls)}; first try: {first.detail})"
    return r


def _in_doubt(r) -> float:
    return (r.failure or {}).get("in_doubt_ms", 0.0) / 1e3 if r.verdict in (FAIL, NONSTRICT) else 0.0


def _run_one(ctx, case, server, revision, no_motion):
    if revision not in case.revisions:
        return Result(case, SKIPPED, f"not in revision {revision}")
    if case.motion and no_motion:
        return Result(case, SKIPPED, "moves the robot; --no-motion given")
    if case.needs_reference and server is None:
        return Result(case, SKIPPED, case.needs_reference)
    mark = ctx.link.mark()
    t0 = time.monotonic()
    failed = None
    try:
        detail = case.run(ctx) or "ok"
        verdict = PASS
    except CaseSkipped as exc:
        verdict, detail = SKIPPED, str(exc)
    except CaseFailed as exc:
        verdict, detail = (FAIL if case.level == "MUST" else NONSTRICT), str(exc)
        failed = exc
    except Babbling as exc:  # a MUST of §1 whatever the case: a board answers only when asked
        log = ctx.link.log[mark:]
        return Result(case, FAIL, str(exc), log, time.monotonic() - t0,
                      _where(CaseFailed(str(exc), Rule.BABBLING), log), babbling=True)
    except Exception as exc:  # a device that answers nonsense must not end the run
        verdict, detail = (FAIL if case.level == "MUST" else NONSTRICT), \
            f"{type(exc).__name__}: {exc}"
        failed = CaseFailed(detail, "internal")
    finally:
        if case.motion:
            ctx.stop_motion()
    log = ctx.link.log[mark:]
    failure = None
    if failed is not None:
        failure = _where(failed, log)
        cause = getattr(failed, "cause", None) or case.cause
        if cause:   # what the failure means, as the case (or its check) names it
            failure["cause"] = cause
    return Result(case, verdict, detail, log, time.monotonic() - t0, failure)


def _where(exc, log):
    """Where a failure came from: its rule, step, command and the exchange (index in log);
    a case's own check names the last exchange before it failed."""
    index = next((i for i, e in enumerate(log) if e is exc.exchange), None)
    if index is None and log:
        index = max((i for i, e in enumerate(log) if e.step != "restore"), default=len(log) - 1)
    ex = log[index] if index is not None else None
    return {"rule": exc.rule or "case-check", "step": exc.step or (ex.step if ex else "test"),
            "command": exc.command or (ex.command if ex else None), "frame": index,
            "expected": exc.expected,
            # the stall of the host beside the failing exchange, and the part that could explain it
            "host_stall_ms": round(ex.host_stall * 1e3, 1) if ex is not None else 0.0,
            **({"in_doubt_ms": round(exc.in_doubt * 1e3, 1)} if getattr(exc, "in_doubt", 0) else {})}
