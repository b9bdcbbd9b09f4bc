"""Serial conformance cases: generated from the grammar for every command the profile declares,
plus behavioural cases written against PROTOCOL.md (framing, timing, state, E-stop, PF).

Ids: PWR-/DRV- then the command code (or FRM, TIM, STA, EMG) and a number that never changes
meaning: 001 valid request, 002 lowest values, 003 highest values, 004 out of range, 005 bad LRC,
006 bad field syntax.
"""
from __future__ import annotations

import time


from contextlib import contextmanager

from tetra_conformance.spec import settings as S
from tetra_conformance.spec.command import SerialCommand
from tetra_conformance.spec.exchange import OK_ANSWER, REFUSED_ANSWER, bv_estop_description, bv_estop_form
from tetra_conformance.spec.fields import WIRE_LIMITS, Digit, OffsetByte, Padded2
from tetra_conformance.spec.framing import frame_request_fast
from tetra_conformance.spec.procedures import MOTION_READY, PROBE, sample_values

from .case import Case, CaseFailed, CaseSkipped, case_id, check
from .context import Context

PREFIX = {"power": "PWR", "drive": "DRV"}
GARBAGE = bytes((0xFF, 0x00, 0x55))  # bytes before a request that start no frame


def _values(ctx: Context, cmd: SerialCommand, pick: str):
    """Values for every request field: 'mid', 'lo' or 'hi' of its range (spec.procedures)."""
    return sample_values(ctx.grammar, ctx.profile, cmd, pick)


def _out_of_range(ctx, cmd):
    """(values, field name, bad value) with one field just outside its range, or None."""
    base = dict(zip(cmd.request.names, _values(ctx, cmd, "mid")))
    for f in cmd.request.fields:
        if f.table and f.key is None:
            continue
        rng = ctx.grammar.field_range(cmd, f, base)
        if not rng:
            continue
        for bad in (rng[1] + 1, rng[0] - 1):
            if bad < 0 and isinstance(f, (Digit, Padded2, OffsetByte)):
                continue  # a '-' in a packed digit is a syntax error; -1 as one byte is 255
            if bad > WIRE_LIMITS[type(f)][1]:
                continue
            vals = dict(base, **{f.name: int(bad)})
            return list(vals.values()), f.name, bad
    return None


def _param_before(ctx, cmd, vals):
    """The current value of the parameter a PW/XB write would change, or None."""
    if cmd.code == "PW":
        return ctx.ask("PR")[0].values[vals[0]]
    if cmd.code == "XB":
        return ctx.ask("XL", (vals[0],))[0].fields["value"]
    return None


def generated_cases(board: str, ctx_grammar, profile) -> list[Case]:
    cases = []
    P = PREFIX[board]
    for cmd in ctx_grammar.enabled(board):  # what a device of this profile answers (§4.2, §8)
        sec = f"{cmd.section} ({cmd.code})"
        mk = lambda n, title, fn, level="MUST", motion=cmd.motion, c=cmd: Case(  # noqa: E731
            case_id(f"{P}-{c.code}-{n:03d}", c.revisions), title + (" [moves the robot]" if motion else ""), sec, level,
            board, fn, motion=motion, revisions=c.revisions, command=c.code)

        def valid(pick):
            def run(ctx, cmd=cmd, pick=pick):
                ctx.setup(cmd.requires)
                vals = _values(ctx, cmd, pick)
                old = _param_before(ctx, cmd, vals)
                try:
                    d, _ = ctx.ask(cmd.code, vals)
                finally:
                    if old is not None:  # a parameter write: put the value back at once
                        with ctx.step("restore"):
                            ctx.ask(cmd.code, [vals[0], old])
                return f"{cmd.code}{vals or ''} -> {d.kind} {d.fields or list(d.values)[:6]}"
            return run

        cases.append(mk(1, f"{cmd.code}: a valid request gets an answer of the declared shape",
                        valid("mid")))
        if cmd.request.fields:
            cases.append(mk(2, f"{cmd.code}: the lowest values of every field are accepted", valid("lo")))
            cases.append(mk(3, f"{cmd.code}: the highest values of every field are accepted", valid("hi")))

            def out_of_range(ctx, cmd=cmd):
                bad = _out_of_range(ctx, cmd)
                if bad is None:
                    raise CaseSkipped("no field with a range that can be exceeded on the wire")
                vals, name, v = bad
                ctx.setup(cmd.requires)
                raw = ctx.frame(cmd.code, vals)
                ex = ctx.send(raw, cmd.code)
                flag = ctx.expected(raw).flag
                ctx.judge(ex, cmd.code, flag)
                return f"{name} = {v} refused with 0x{flag:02X}"
            cases.append(mk(4, f"{cmd.code}: a value out of range is refused with 0x32", out_of_range,
                            motion=False))

        def bad_lrc(ctx, cmd=cmd):
            raw = bytearray(ctx.frame(cmd.code, _values(ctx, cmd, "mid")))
            raw[-1] ^= 0x5A
            return ctx.expect_error_answer(bytes(raw), cmd.code, f"{cmd.code} with a bad LRC")
        cases.append(mk(5, f"{cmd.code}: a frame with a bad LRC is refused (§3)", bad_lrc, motion=False))

        if cmd.request.fields and not cmd.binary_request:
            def bad_syntax(ctx, cmd=cmd):
                raw = ctx.frame(cmd.code, _values(ctx, cmd, "mid"))
                body = raw[1:-2]
                at = len(cmd.code)
                if isinstance(cmd.request.fields[0], OffsetByte):
                    # every byte is a mask in this encoding (§8): an extra byte is the bad syntax
                    return ctx.expect_error_answer(frame_request_fast(body + b"x"), cmd.code,
                                                   f"{cmd.code} with a byte after its one-byte mask "
                                                   f"(power.mask_encoding = byte)")
                body = body[:at] + b"x" + body[at + 1:]
                return ctx.expect_error_answer(frame_request_fast(body), cmd.code,
                                               f"{cmd.code} with a letter where a digit belongs")
            cases.append(mk(6, f"{cmd.code}: a letter where a digit belongs is refused with 0x31 (§3, §7)",
                            bad_syntax, motion=False))
    return cases


# --- behavioural cases -------------------------------------------------------------------------

def _read_code(board):
    return PROBE[board]


def behavioural_cases(board: str) -> list[Case]:
    P = PREFIX[board]
    R = _read_code(board)
    out = []

    def add(id_, title, section, fn, level="MUST", motion=False, needs_reference="", setting=None):
        out.append(Case(f"{P}-{id_}", title + (" [moves the robot]" if motion else ""), section,
                        level, board, fn, motion=motion, needs_reference=needs_reference,
                        setting=setting))

    def unknown(ctx):
        return ctx.expect_error_answer(frame_request_fast(b"ZZ"), None, "the unknown command ZZ")
    add("GEN-001", "an unknown command gets 0x31 (§3, §7)", "§3, §7", unknown)

    def answered_after(ctx, prefix, what):
        ex = ctx.send(prefix + ctx.frame(R), R)
        frames, _ = ctx.replies(ex, R)
        ctx.check_answered(frames and frames[-1].ok and frames[-1].command == R, ex,
                           f"{what}: no clean {R} answer ({ex.received.hex(' ') or 'nothing'})",
                           missing=not frames)

    def garbage_first(ctx):
        answered_after(ctx, GARBAGE, "garbage before STX")
        return "answered after the garbage"
    add("FRM-001", "garbage before STX does not stop the next request being answered", "§2.1, §7",
        garbage_first)

    def split(ctx):
        raw = ctx.frame(R)
        ctx.link.drain()
        pause = min(0.005, ctx.inter_byte / 4)
        t0 = time.monotonic()
        ctx.link.write_ahead(raw[:2])  # recorded with the rest: the report shows both pieces
        ctx.link.pause(pause)
        host_gap = time.monotonic() - t0
        ex = ctx.send(raw[2:], R, drain=False)
        try:
            d = ctx.judge(ex, R)
        except CaseFailed as exc:
            # pieces the host kept apart past the inter-byte timeout (we wrote the second late,
            # or a board sharing this host read it late) are rightly not answered: our stall,
            # not the board's fault; the run judges again
            if not ex.received and max(host_gap, ex.target_stall + pause) >= ctx.inter_byte:
                exc.in_doubt = max(exc.in_doubt, host_gap - pause, ex.target_stall)
            raise
        return f"split request answered: {d.raw.hex(' ')}"
    add("FRM-002", "a request written in two pieces is answered", "§2.1", split)

    def back_to_back(ctx):
        raw = ctx.frame(R) + ctx.frame("CG" if board == "drive" else "PF")
        ex = ctx.send(raw, None, frames=2)
        frames, strays = ctx.replies(ex)
        ctx.check_answered(len(frames) == 2 and not strays and all(f.lrc_ok for f in frames), ex,
                           f"two requests back to back: expected two clean answers, got "
                           f"{ex.received.hex(' ') or 'nothing'}", missing=len(frames) < 2)
        return "both answered in order"
    add("FRM-003", "two requests back to back get two answers", "§1, §2.1", back_to_back)

    def new_stx(ctx):
        answered_after(ctx, frame_request_fast(b"PE6")[:-2], "a new STX inside a frame")
        return "the restarted frame was answered"
    add("FRM-004", "a new STX inside a frame restarts the frame (§7)", "§7", new_stx)

    def unframeable(ctx):
        raw = frame_request_fast(b"A" * 80)[:-2]  # a request cut before its ETX
        r = ctx.expect_error_answer(raw, None, f"{len(raw)} bytes without ETX")
        d, _ = ctx.ask(R)  # and the board still answers
        return r + "; still answering"
    add("FRM-005", "a frame with no ETX is answered as the profile says, and the board keeps answering",
        "§3, §7", unframeable)

    def timing(ctx):
        d, ex = ctx.ask(R)
        return f"first byte after {ex.first_byte * 1e3:.2f} ms, last after {ex.last_byte * 1e3:.2f} ms"
    add("TIM-001", "an answer arrives within the profile's timeout, in one burst", "§1", timing)

    if board == "power":
        def binary_etx(ctx):
            before, _ = ctx.ask("PI")
            try:
                ctx.ask("PO", (3,))
                d, _ = ctx.ask("PI")
                check(d.fields.get("out_bits") == 3, f"PI after PO3: out_bits {d.fields.get('out_bits')}")
            finally:
                ctx.ask("PO", (before.fields["out_bits"],))
            return "a binary answer holding 0x03 was read by NUM"
        add("FRM-006", "0x03 inside a binary answer: the frame is cut by NUM (§2.3)", "§2.3", binary_etx)

        def pe_po_pi(ctx):
            before, _ = ctx.ask("PI")
            try:
                ctx.ask("PO", (0xA5,))
                d, _ = ctx.ask("PI")
                check(d.fields["out_bits"] == 0xA5, f"PO165 then PI: out_bits {d.fields['out_bits']}")
                ctx.ask("Po", (0, 0))
                d, _ = ctx.ask("PI")
                check(d.fields["out_bits"] == 0xA4, f"Po0;0 then PI: out_bits {d.fields['out_bits']}")
            finally:
                ctx.ask("PO", (before.fields["out_bits"],))
            return "PO and Po read back through PI"
        add("STA-001", "what PO and Po set, PI reads back", "§4 (PO, Po, PI)", pe_po_pi)

        def pe_pd(ctx):
            rb = ctx.grammar.lookup("PE", "power").read_back  # PD's power status, bits 0-5
            d, _ = ctx.ask(rb.reader)
            before = rb.shown(d.fields)
            try:
                ctx.ask("PE", (42,))
                d, _ = ctx.ask(rb.reader)
                check(rb.shown(d.fields) == 42, f"PE42 then PD: power bits 0x{rb.shown(d.fields):02X}")
            finally:
                ctx.ask("PE", (before,))
            return "PE reads back in PD's power status"
        add("STA-002", "what PE sets, PD's power status reads back", "§4 (PE, PD)", pe_pd, level="SHOULD")

        def pw_pf(ctx):
            d, _ = ctx.ask("PR")
            old = d.values[24]
            new = 280 if old != 280 else 281
            try:
                ctx.ask("PW", (24, new))
                ctx.ask("PF")
                d, _ = ctx.ask("PR")
                check(d.values[24] == new, f"PW24;{new} + PF, then PR word 24 = {d.values[24]}")
                if ctx.reference is not None:
                    ctx.event("restart")  # applied in the server's own thread
                    d, _ = ctx.ask("PR")
                    check(d.values[24] == new, f"after a restart PR word 24 = {d.values[24]}, not {new}")
            finally:
                ctx.ask("PW", (24, old))
                ctx.ask("PF")
            return f"parameter 24 = {new} survived PF" + (" and a restart" if ctx.reference else "")
        add("STA-003", "parameters written with PW survive PF (and a restart)", "§4 (PW, PF, PR)", pw_pf)

    if board == "drive":
        def boots_in_position(ctx):
            ctx.setup(("position_mode", "servo_on"))
            e0 = ctx.ask("AC0")[0].fields
            ctx.ask("BE", (100, 100))
            ctx.link.pause(0.3)
            e1 = ctx.ask("AC0")[0].fields
            ctx.ask("BE", (0, 0))
            check(e0 == e1, f"BE in position mode moved the wheels: {e0} -> {e1}")
            return "BE in position mode: OK and no motion"
        add("STA-001", "velocity commands in position mode are accepted and move nothing", "§5",
            boots_in_position, motion=True)

        def moves(ctx):
            ctx.setup(MOTION_READY)
            e0 = ctx.ask("AC0")[0].fields
            ctx.ask("BE", (100, 100))
            ctx.link.pause(0.3)
            e1 = ctx.ask("AC0")[0].fields
            ctx.ask("BE", (0, 0))
            check(e1["left"] > e0["left"] and e1["right"] > e0["right"],
                  f"BE100;100 in velocity mode: encoders {e0} -> {e1}")
            return f"encoders moved {e0} -> {e1}"
        add("STA-002", "in velocity mode with the servo on, BE moves the wheels", "§5", moves, motion=True)

        def watchdog(ctx):
            timeout = ctx.ask("XL", (30,))[0].fields["value"] / 1000
            if not 0 < timeout <= 10:
                raise CaseSkipped(f"parameter 30 is {timeout * 1e3:.0f} ms: too long to wait for")
            ctx.setup(MOTION_READY)
            ctx.ask("BE", (50, 50))
            ctx.link.pause(timeout + 0.3)
            # An AC0 is itself a command, so it would feed the watchdog: read twice, apart.
            a = ctx.ask("AC0")[0].fields
            ctx.link.pause(0.2)
            b = ctx.ask("AC0")[0].fields
            ctx.ask("BE", (0, 0))
            check(a == b, f"the wheels still turn {timeout:.1f} s after the last command: {a} -> {b}")
            return f"stopped after the {timeout * 1e3:.0f} ms watchdog"
        add("STA-003", "the communication watchdog (parameter 30) stops the wheels", "§5 (BE)",
            watchdog, motion=True)

        def xd_servo(ctx):
            ctx.setup(("servo_on",))
            ex = ctx.send(ctx.frame("XD"), "XD")
            ctx.judge(ex, "XD", REFUSED_ANSWER)
            ctx.setup(("servo_off",))
            return f"XD refused with 0x{REFUSED_ANSWER:02X} while the servo is on"
        add("STA-004", "XD is refused while the servo is on", "§5 (XD)", xd_servo)

        def cx_servo(ctx):
            ctx.setup(("servo_on",))
            ctx.judge(ctx.send(ctx.frame("CX", (0, 0, 900)), "CX"), "CX", REFUSED_ANSWER)
            ctx.setup(("servo_off",))
            ctx.ask("CX", (0, 0, 900))
            with depends(ctx, "drive.ac1_theta"):
                d, _ = ctx.ask("AC1")
                want = _theta_90(ctx)
                check(d.fields["theta"] == want, f"CX0;0;900 then AC1: theta {d.fields['theta']}, "
                                                 f"expected {want}")
            return "CX only with the servo off, and AC1 reads it back; " + reading(ctx, "drive.ac1_theta")
        add("STA-005", "CX is refused with the servo on and works with it off", "§5 (CX, AC1)", cx_servo,
            setting="drive.ac1_theta")

        def estop(ctx):
            key = "drive.bv_estop_reply"
            ctx.setup(MOTION_READY)
            ctx.event("estop", "on")
            try:
                ex = ctx.send(ctx.frame("BV", (100, 100)), "BV")
                got = ex.received
                follows = bv_estop_form(got)
                check(follows == ctx.profile.setting(key),
                      f"BV under E-stop: got {got.hex(' ') or 'nothing'}, expected "
                      f"{bv_estop_description(ctx.profile.setting(key))}{_follows(ctx, key, follows)}")
                d, _ = ctx.ask("AA")
                check(d.fields["estop"] == 1, "AA DATA6 does not show the E-stop")
            finally:
                ctx.event("estop", "off")
            return f"BV answers the E-stop as the profile says and AA shows it; {reading(ctx, key)}"
        add("EMG-001", "under E-stop BV answers as the profile says (02 32 03 31 on real boards), "
            "AA shows it", "§2.4, §5, §8", estop,
            needs_reference="the E-stop must be pressed by hand on real hardware",
            setting="drive.bv_estop_reply")
    return out


# --- the disputed readings of PROTOCOL.md §8 ------------------------------------------------------
# Each case checks the one setting it names against the profile the run uses, and on failure
# says which reading the device follows instead, so a firmware vendor sees where their board
# stands (run `check --profile manual` and `--profile default`).

def reading(ctx, key) -> str:
    """'depends on the profile: drive.aa_idle_error = 0x30 [host] (profile default)'"""
    v = ctx.profile.setting(key)
    alt = S.setting(key).alternative(v)
    return f"depends on the profile: {key} = {_shown(v)} {alt.tags() if alt else ''} (profile {ctx.profile.name})"


def _shown(v):
    return f"0x{v:02X}" if isinstance(v, int) and not isinstance(v, bool) and v > 9 else repr(v)


def _follows(ctx, key, value) -> str:
    if value is None or value == ctx.profile.setting(key):
        return f" [{reading(ctx, key)}]"
    return f": the device follows {key} = {_shown(value)}, not the profile's [{reading(ctx, key)}]"


def _first_flag(ctx, ex, code):
    """The FLAG of the first answer frame to `ex`, or None (no answer, or not a FLAG answer)."""
    frames, _ = ctx.replies(ex, code)
    return frames[0].flag if frames and frames[0].kind == "ascii" else None


@contextmanager
def follows_on_failure(ctx, key, follows):
    """A failure inside says which reading of `key` the device follows (`follows`: the
    alternative its answer matches, or None when it matches none)."""
    try:
        yield
    except CaseFailed as exc:
        exc.args = (f"{exc}{_follows(ctx, key, follows)}",)  # keeps its rule, exchange and step
        raise


@contextmanager
def depends(ctx, key):
    """Any failure inside names the setting the verdict depends on."""
    try:
        yield
    except CaseFailed as exc:
        if key in str(exc):
            raise
        exc.args = (f"{exc} [{reading(ctx, key)}]",)  # keeps its rule, exchange and step
        raise


def _theta_90(ctx):
    """What AC1 shows for θ = 90° under this profile's declaration (drive.ac1_theta)."""
    f = ctx.grammar.lookup("AC1", "drive").reply.payload.fields[2]
    v = 900 if f.unit == "0.1 deg" else 90
    return float(v) if f.decimals else v


def _wire(alt):
    return alt.wire.strip('"').encode() if alt.wire.startswith('"') else None


def profile_cases(board: str) -> list[Case]:
    P = PREFIX[board]
    out = []

    def add(n, key, title, fn, motion=False):
        s = S.setting(key)
        out.append(Case(f"{P}-PRF-{n:03d}", f"{title} (depends on the profile: {key})",
                        s.section, "MUST", board, fn, motion=motion, setting=key))

    if board == "drive":
        def aa_idle(ctx, key="drive.aa_idle_error"):
            ctx.ask("CG")  # no motor error
            d, _ = ctx.ask("AA")
            want = ctx.profile.setting(key)
            got = {d.fields["left_error"], d.fields["right_error"]}
            check(got == {want}, f"AA at idle: error bytes {', '.join(f'0x{b:02X}' for b in sorted(got))}, "
                                 f"expected 0x{want:02X}{_follows(ctx, key, got.pop() if len(got) == 1 else None)}")
            return f"AA idle error bytes 0x{want:02X}; {reading(ctx, key)}"
        add(1, "drive.aa_idle_error", "AA's error bytes at idle", aa_idle)

        def bv_heading(ctx, key="drive.bv_heading"):
            ctx.setup(("servo_off",))
            ctx.ask("CX", (0, 0, 900))
            ctx.setup(MOTION_READY)
            try:
                with depends(ctx, key):
                    d, _ = ctx.ask("BV", (0, 0))
            finally:
                ctx.setup(("servo_off",))
            got = d.fields["heading"]
            by_value = {"0.1deg": 900, "0.01deg": 9000}
            want = by_value[ctx.profile.setting(key)]
            follows = next((k for k, v in by_value.items() if v == got), None)
            check(got == want, f"BV heading after CX0;0;900: {got}, expected {want}{_follows(ctx, key, follows)}")
            return f"BV heading {got} at 90°; {reading(ctx, key)}"
        add(2, "drive.bv_heading", "BV's heading unit: 90° reads 900 (0.1°) or 9000 (0.01°)", bv_heading)

        def ac1_theta(ctx, key="drive.ac1_theta"):
            ctx.setup(("servo_off",))
            ctx.ask("CX", (0, 0, 900))
            ex = ctx.send(ctx.frame("AC1"), "AC1")
            frames, _ = ctx.replies(ex, "AC1")
            check(frames and len(frames[0].raw) == 34,
                  f"AC1: no 30-byte answer ({ex.received.hex(' ') or 'nothing'}) [{reading(ctx, key)}]")
            theta = frames[0].raw[22:32]
            alts = {a.value: _wire(a) for a in S.setting(key).alternatives}
            want = alts[ctx.profile.setting(key)]
            follows = next((k for k, w in alts.items() if w == theta), None)
            check(theta == want, f"AC1 θ at 90°: {theta.decode('latin-1')!r}, expected "
                                 f"{want.decode()!r}{_follows(ctx, key, follows)}")
            return f"AC1 θ {theta.decode()!r} at 90°; {reading(ctx, key)}"
        add(3, "drive.ac1_theta", "AC1's θ at 90°: its unit and format", ac1_theta)

        def drive_pe(ctx, key="drive.pe_command"):
            answered = ctx.profile.setting(key) == "answered"
            unknown_answer = ctx.profile.answer("drive", "unknown_command")  # None: silence
            for mask in (255, 127):  # charging relay on, then off (as found on a robot at rest)
                raw = ctx.frame("PE", (mask,))
                ex = ctx.send(raw, "PE", wait=None if answered or unknown_answer is not None else ctx.timeout)
                flag = _first_flag(ctx, ex, "PE")
                follows = {OK_ANSWER: "answered", unknown_answer: "unknown"}.get(flag)
                with follows_on_failure(ctx, key, follows):
                    if answered:
                        ctx.judge(ex, "PE", OK_ANSWER)
                    elif unknown_answer is None:
                        check(not ex.received, f"PE{mask} on the drive port: expected no answer "
                                               f"(profile), got {ex.received.hex(' ')}")
                    else:
                        ctx.judge(ex, "PE", unknown_answer)
            return f"PE255 / PE127 {'answered 0x30' if answered else 'refused as unknown'}; {reading(ctx, key)}"
        add(4, "drive.pe_command", "PE255 / PE127 on the drive port (charging relay)", drive_pe)

        def param6(ctx, key="drive.parameter_6"):
            ex = ctx.send(ctx.frame("XL", (6,)), "XL")
            frames, _ = ctx.replies(ex, "XL")
            answered = bool(frames) and ctx.judge_.is_success("XL", frames[0])
            follows = "known" if answered else ("unknown" if _first_flag(ctx, ex, "XL") == REFUSED_ANSWER else None)
            with follows_on_failure(ctx, key, follows):
                if ctx.profile.setting(key) == "known":
                    d = ctx.judge(ex, "XL")
                    return f"XL6 = {d.fields['value']}; {reading(ctx, key)}"
                ctx.judge(ex, "XL", REFUSED_ANSWER)
            return f"XL6 refused with 0x{REFUSED_ANSWER:02X} (no such parameter); {reading(ctx, key)}"
        add(5, "drive.parameter_6", "drive parameter 6 exists (XL6)", param6)

    if board == "power":
        def extensions(ctx, key="power.extensions"):
            ex = ctx.send(ctx.frame("PV"), "PV")
            frames, _ = ctx.replies(ex, "PV")
            answered = bool(frames) and ctx.judge_.is_success("PV", frames[0])
            unknown_answer = ctx.profile.answer("power", "unknown_command")  # None: silence
            follows = True if answered else (False if _first_flag(ctx, ex, "PV") == unknown_answer else None)
            with follows_on_failure(ctx, key, follows):
                if ctx.profile.setting(key):
                    d = ctx.judge(ex, "PV")
                    return f"PV answered ({len(d.values)} words); {reading(ctx, key)}"
                if unknown_answer is None:
                    check(not ex.received, f"PV: expected no answer (profile), got {ex.received.hex(' ')}")
                else:
                    ctx.judge(ex, "PV", unknown_answer)
            return f"PV refused as unknown; {reading(ctx, key)}"
        add(1, "power.extensions", "the §4.2 set is answered (PV)", extensions)

        def mask(ctx, key="power.mask_encoding"):
            before = ctx.ask("PI")[0].fields["out_bits"]
            forms = {"decimal": frame_request_fast(b"PO10"), "byte": frame_request_fast(b"PO:")}
            mine = ctx.profile.setting(key)
            try:
                ex = ctx.send(forms[mine], "PO")
                frames, _ = ctx.replies(ex, "PO")
                ok = bool(frames) and frames[0].flag == OK_ANSWER
                follows = mine if ok else None
                if not ok:  # which reading does it follow, then?
                    other = next(k for k in forms if k != mine)
                    ex2 = ctx.send(forms[other], "PO")
                    f2, _ = ctx.replies(ex2, "PO")
                    follows = other if f2 and f2[0].flag == OK_ANSWER else None
                check(ok, f"PO with mask 10 as {'PO10' if mine == 'decimal' else 'PO:'}: "
                          f"{ex.received.hex(' ') or 'no answer'}{_follows(ctx, key, follows)}")
                with depends(ctx, key):
                    d, _ = ctx.ask("PI")
                    check(d.fields["out_bits"] == 10, f"PI after PO mask 10: out_bits {d.fields['out_bits']}")
            finally:
                ctx.ask("PO", (before,))
            return f"mask 10 sent as {'PO10' if mine == 'decimal' else 'PO:'} reads back 10; {reading(ctx, key)}"
        add(2, "power.mask_encoding", "a PO mask of 10 in the profile's encoding reads back in PI", mask)

        def pn_words(ctx, key="power.binary_words.PN"):
            ex = ctx.send(ctx.frame("PN"), "PN")
            frames, _ = ctx.replies(ex, "PN")
            check(frames and frames[0].kind == "binary",
                  f"PN: no binary answer ({ex.received.hex(' ') or 'nothing'}) [{reading(ctx, key)}]")
            n, want = len(frames[0].values), ctx.profile.setting(key)
            follows = n if S.setting(key).alternative(n) else None
            check(n == want, f"PN answers {n} word(s), expected {want}{_follows(ctx, key, follows)}")
            return f"PN answers {n} words; {reading(ctx, key)}"
        add(3, "power.binary_words.PN", "PN answers the profile's number of words", pn_words)
    return out


def serial_cases(board, grammar, profile):
    return generated_cases(board, grammar, profile) + behavioural_cases(board) + profile_cases(board)
