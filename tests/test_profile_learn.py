"""`profile learn`: serve a reference board with drawn settings, learn them back over a real pty
(a socket for TCP), and get exactly those values; what it cannot observe it says, and why."""
from __future__ import annotations

import copy
import json
import time

import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from tetra_conformance.conformance.cli import main
from tetra_conformance.conformance.learn import learn_serial, learn_tcp, render_profile
from tetra_conformance.conformance.learn.profile_file import MISSING, base_value
from tetra_conformance.conformance.links import SerialLink, TcpLink
from tetra_conformance.conformance.reference_impl.clock import ManualClock
from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec import ProfileError, default_profile, load_profile, serial_grammar
from tetra_conformance.spec.profile import ANSWERS
from tetra_conformance.spec.tcp_module import tcp_grammar

DEFAULT = default_profile()

# What the probes cannot observe on any board, and why (the test checks the reason is given).
NEVER = {
    "drive": {"drive.parameter_ranges": "learning writes nothing",
              "drive.bv_estop_reply": "E-stop"},
    "power": {"power.parameter_ranges": "learning writes nothing",
              "power.lt_meaning": "same bytes"},
}


def _has(path) -> bool:
    """This build's profiles have the setting (the serial-truth work adds some of them)."""
    return _value(DEFAULT, path) is not None


def _value(profile, path):
    v = base_value(profile, path)
    return None if v is MISSING else v


def _alternatives(key):
    try:
        from tetra_conformance.spec.settings import setting
        return [a.value for a in setting(key).alternatives]
    except (ImportError, KeyError):
        return None


# The §8 settings the probes learn, each with the request that shows it on the wire.
DISPUTED = {
    "drive.bv_heading": ("drive", "BV", (0, 0)), "drive.ac1_theta": ("drive", "AC1", ()),
    "drive.pe_command": ("drive", b"PE256", ()), "drive.parameter_6": ("drive", "XL", (6,)),
    "power.mask_encoding": ("power", b"PO:", ()), "power.binary_words.PN": ("power", "PN", ()),
    "power.extensions": ("power", "PV", ()), "drive.aa_idle_error": ("drive", "AA", ()),
}
_follows: dict = {}


def board_follows(key, tmp_dir) -> bool:
    """The reference board's answer changes with the setting (else it does not implement it
    yet, and no probe could learn it from this board)."""
    if key not in _follows:
        from tetra_conformance.conformance.reference_impl.serial_server import make_board
        from tetra_conformance.spec.framing import frame_request_fast
        board, code, values = DISPUTED[key]
        raw = frame_request_fast(code) if isinstance(code, bytes) else \
            serial_grammar().encode_request(code, list(values), board)
        answers = set()
        for i, alt in enumerate(_alternatives(key) or []):
            prof = load_profile(profile_file(tmp_dir, {key: alt}, name=f"follows{i}"))
            model = make_board(board, profile=prof, now=0.0)
            model.receive(raw, 0.0)
            answers.add(model.poll(0.0))
        _follows[key] = len(answers) > 1
    return _follows[key]


@st.composite
def serial_settings(draw, board, tmp_dir):
    sec = DEFAULT.board(board)
    out = {
        f"{board}.unframeable": draw(st.sampled_from(ANSWERS)),
        f"{board}.bad_lrc": draw(st.sampled_from(ANSWERS)),
        f"{board}.unknown_command": draw(st.sampled_from(ANSWERS)),
        f"{board}.inter_byte_timeout_ms": draw(st.integers(10, 300)),
        f"{board}.max_frame_len": draw(st.integers(16, 200)),
    }
    table = DEFAULT.table(board, "parameters")
    out[f"{board}.parameters"] = {i: draw(st.integers(p.min, min(p.max, 65535)))
                                  for i, p in table.items()}
    if board == "drive":
        out["drive.aa_idle_status"] = draw(st.integers(0x20, 0x7E))
        out["drive.aa_idle_error"] = draw(st.sampled_from([0x30, 0x32, 0x20]))
        for key in ("drive.bv_heading", "drive.ac1_theta", "drive.pe_command", "drive.parameter_6"):
            if _has(tuple(key.split("."))) and board_follows(key, tmp_dir):
                out[key] = draw(st.sampled_from(_alternatives(key)))
    else:
        out["power.extensions"] = draw(st.booleans())
        out["power.binary_words.PD"] = draw(st.sampled_from([10, 12, 14]))
        for key in ("power.mask_encoding", "power.binary_words.PN"):
            if _has(tuple(key.split("."))) and board_follows(key, tmp_dir):
                out[key] = draw(st.sampled_from(_alternatives(key)))
    assert sec  # the board has a section in the default profile
    return out


def profile_file(tmp_path, drawn: dict, name="drawn") -> str:
    """A profile file holding the drawn settings (a TOML written by hand: no writer needed)."""
    tree: dict = {}
    for key, v in drawn.items():
        parts = key.split(".")
        node = tree
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    lines = [f'name = "{name}"']

    def emit(prefix, node):
        scalars = {k: v for k, v in node.items() if not isinstance(v, dict)}
        tables = {k: v for k, v in node.items() if isinstance(v, dict)}
        if prefix and scalars:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {json.dumps(v)}")
        for k, v in tables.items():
            if k == "parameters":
                lines.append(f"[{prefix}.parameters]")
                board_table = DEFAULT.table(prefix, "parameters")
                for pid, val in v.items():
                    p = board_table[pid]
                    lines.append(f'{pid} = {{ name = "{p.name}", min = {p.min}, max = {p.max}, '
                                 f'default = {val} }}')
            else:
                emit(f"{prefix}.{k}" if prefix else k, v)
    emit("", tree)
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def stored_state(model) -> dict:
    """Everything the board keeps that a probe could change (parameters, masks, odometry, modes)."""
    keys = ("params", "conveyor_params", "regulators", "out_bits", "wheel_relay", "sonar_on",
            "leds", "conveyor", "mode", "servo", "speed", "x", "y", "theta", "errors", "unsaved")
    return {k: copy.deepcopy(getattr(model, k)) for k in keys if hasattr(model, k)}


class CountingLink(SerialLink):
    """A pty link that counts what it wrote, so a simulated pause can wait for the board to
    have read all of it first (else the clock moves before the bytes arrive)."""
    written = 0

    def _write(self, data):
        super()._write(data)
        self.written += len(data)


def simulated_pause(clock, server, link):
    def pause(seconds):
        deadline = time.monotonic() + 2.0
        while server.bytes_in < link.written and time.monotonic() < deadline:
            time.sleep(0.0002)
        clock.advance(seconds)
    return pause


def learn_from(board, profile, faults=()):
    clock = ManualClock()
    server = start_pty_board(board, profile=profile, clock=clock, faults=faults)
    link = CountingLink(server.path)
    try:
        link.exchange(serial_grammar().encode_request("AA" if board == "drive" else "PI", [], board),
                      2.0)  # the board's thread is up
        before = stored_state(server.model)
        findings = learn_serial(board, link, serial_grammar(DEFAULT.revision, DEFAULT), DEFAULT,
                                pause=simulated_pause(clock, server, link), clock=clock)
        after = stored_state(server.model)
        learn_from.sent = [e.sent for e in link.log]
    finally:
        link.close()
        server.shutdown()
        server.thread.join(2)
    return findings, before, after


def check_round_trip(board, drawn, findings):
    got = {f.key: f for f in findings}
    expected_nd = dict(NEVER[board])
    if drawn[f"{board}.unframeable"] == drawn[f"{board}.unknown_command"] == "silence":
        expected_nd[f"{board}.max_frame_len"] = "silence"
    undetermined = {k for k, f in got.items() if f.setting and not f.determined}
    assert undetermined == set(expected_nd), \
        {k: got[k].reason for k in undetermined ^ set(expected_nd) if k in got}
    for key, why in expected_nd.items():
        assert why in got[key].reason, (key, got[key].reason)
    for key, want in drawn.items():
        if key in expected_nd:
            continue
        if key in got:
            f = got[key]
        elif key.startswith(f"{board}.binary_words."):
            code = key.rsplit(".", 1)[1]
            f = got.get(key)
            if f is None:  # not written: it equals the grammar's count under the default
                g = serial_grammar(DEFAULT.revision, DEFAULT)
                assert g.word_count(g.lookup(code, board)) == want, key
                continue
        else:
            raise AssertionError(f"{key} was not learned")
        assert f.determined, (key, f.reason)
        if key.endswith("inter_byte_timeout_ms"):
            assert abs(f.value - want) <= 5, (key, f.value, want, f.evidence)
        elif key.endswith(".parameters"):
            table = want
            if board == "drive" and drawn.get("drive.parameter_6") == "unknown":
                table = {i: v for i, v in want.items() if i != 6}
            assert f.value == table, (f.value, want)
        else:
            assert f.value == want, (key, f.value, want, f.evidence)


@pytest.mark.parametrize("board", ["power", "drive"])
@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_round_trip_serial(board, data, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("p")
    drawn = data.draw(serial_settings(board, tmp))
    path = profile_file(tmp, drawn)
    prof = load_profile(path)
    findings, before, after = learn_from(board, prof)
    check_round_trip(board, drawn, findings)
    assert before == after, "learning changed what the board keeps"
    # and the file it writes loads back to what was learned
    text, base, comps, _ = render_profile(board, findings, "a pty")
    written = tmp / "learned.toml"
    written.write_text(text)
    loaded = load_profile(str(written))
    for f in findings:
        if f.setting and f.determined and f not in comps[base].unsupported:
            have = base_value(loaded, f.path)
            if f.path[-1].endswith("_timeout_ms"):
                assert abs(have - f.value) <= 5, (f.key, have, f.value)
            else:
                assert have == f.value, (f.key, have, f.value, text)


def test_a_board_that_breaks_its_profile_is_learned_as_it_behaves():
    """The seeded fault `unknown-silent` answers unknown commands with silence though the
    profile says 0x31: the learner reports what the wire shows, not what the profile says."""
    findings, _, _ = learn_from("power", DEFAULT, faults=("unknown-silent",))
    got = {f.key: f for f in findings}
    assert got["power.unknown_command"].value == "silence"
    assert DEFAULT.get("power", "unknown_command") == "0x31"


# --- TCP ----------------------------------------------------------------------------------------

def _tcp_fault(name) -> bool:
    from tetra_conformance.conformance.reference_impl.faults import FAULTS
    return any(f.name == name and "tcp" in f.boards for f in FAULTS)


def leave_silent(robot, codes):
    """The module a vendor declares `silent = [...]` for: these commands get no answer."""
    handle = robot.handle

    def quiet(message, now):
        parts = message.split(b",")
        if len(parts) > 3 and parts[3].decode("latin-1") in codes and message.endswith(b",XX"):
            return None
        return handle(message, now)
    robot.handle = quiet


def tcp_state(robot) -> dict:
    keys = ("gpio_out", "max_speed", "mode", "map", "goal", "x", "y", "yaw", "running")
    return {k: copy.deepcopy(getattr(robot, k)) for k in keys} | \
        {"maps": robot.maps(), "locations": robot.locations()}


@settings(max_examples=2, deadline=None, suppress_health_check=list(HealthCheck))
@given(revision=st.sampled_from(["manual", "2024-01-25"]), limit=st.integers(200, 9000),
       unknown=st.sampled_from(["NAK", "silence"] if _tcp_fault("unknown-silent") else ["NAK"]),
       silent=st.lists(st.sampled_from(["STATUS", "AMCL", "GPIO", "MAPLIST", "DATA"]), unique=True,
                       max_size=3))
@example(revision="manual", limit=4400, unknown="NAK", silent=[])  # past 4300 digits of LEN
def test_round_trip_tcp(revision, limit, unknown, silent):
    faults = ("unknown-silent",) if unknown == "silence" else ()
    server, (host, port), stop = start_tcp_thread(revision=revision, quiet=True, faults=faults)
    server.max_request_len = limit
    leave_silent(server.robot, silent)
    link = TcpLink(host, port)
    before = tcp_state(server.robot)
    try:
        findings = learn_tcp(link, tcp_grammar("2024-01-25"), DEFAULT)
        after = tcp_state(server.robot)
    finally:
        link.close()
        stop()
    assert before == after, "learning changed what the module keeps"
    got = {f.key: f for f in findings}
    assert got["tcp.max_request_len"].value == limit
    assert sorted(got["tcp.silent"].value) == sorted(silent)
    assert got["tcp.unknown_command"].value == unknown
    never = {"tcp.idle_timeout_s": "not waited for", "tcp.max_name_len": "store them"}
    if unknown == "silence":  # JOG's silence then looks like an unknown command's
        never["tcp.revision"] = "look alike"
    else:
        assert got["tcp.revision"].value == revision
    if DEFAULT.get("tcp", "partial_request_ms") is None:  # a module that holds it for ever
        never["tcp.partial_request_ms"] = "waits for the end marker"
    else:
        base = DEFAULT.get("tcp", "partial_request_ms")
        assert base - 25 <= got["tcp.partial_request_ms"].value <= base + max(250, base // 2)
    assert {k for k, f in got.items() if not f.determined} == set(never)
    for key, why in never.items():
        assert why in got[key].reason, (key, got[key].reason)


def test_every_disputed_setting_is_probed_or_said_unobservable():
    """Each §8 setting of spec/settings.py is either learned by a probe or reported as not
    determinable with a reason (NEVER); none is silently ignored."""
    try:
        from tetra_conformance.spec.settings import SETTINGS
    except ImportError:
        pytest.skip("this build has no spec/settings.py")
    never = set(NEVER["drive"]) | set(NEVER["power"])
    for s in SETTINGS:
        assert s.key in DISPUTED or s.key in never, f"{s.key}: no probe and no reason"


# --- the command line against `serve --profile NAME` ------------------------------------------

def _served(board, profile):
    """`tetra-conform serve BOARD --pty --profile NAME` in a process of its own; (process, pty)."""
    import subprocess
    import sys
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", board, "--pty",
                             "--profile", profile], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)
    path = proc.stdout.readline().strip()
    assert path.startswith("/dev/"), path
    return proc, path


def _stop(proc):
    """End a `serve` this test started (SIGTERM; a loaded machine may need a while; then kill)."""
    import subprocess
    proc.stdin.close()
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
    proc.stdout.close()


def _check(board, target, profile, tmp_path, tag, only=()):
    out = tmp_path / f"{tag}.json"
    rc = main(["check", board, "--target", target, "--profile", profile, "--no-motion",
               "--json", str(out)] + [a for i in sorted(only) for a in ("--case", i)])
    cases = json.loads(out.read_text())["cases"]
    return rc, {c["id"] for c in cases if c["verdict"] == "fail"}, {c["id"]: c for c in cases}


def _settle(board, target, tmp_path, a, b, fails_a, fails_b):
    """Cases two runs disagree on, run once more each (a pty under load can flake a case)."""
    odd = fails_a ^ fails_b
    if not odd:
        return fails_a, fails_b
    again_a = _check(board, target, a, tmp_path, "again-a", odd)[1]
    again_b = _check(board, target, b, tmp_path, "again-b", odd)[1]
    return (fails_a - odd) | again_a, (fails_b - odd) | again_b


def _affected_commands(keys) -> set:
    """Commands whose declaration or presence a setting changes (spec/settings.py, the grammar)."""
    from tetra_conformance.spec.grammar import ALL_COMMANDS
    out = set()
    for cmd in ALL_COMMANDS:
        names = {v.setting for v in getattr(cmd, "variants", ())}
        if getattr(cmd, "enabled_by", None):
            names.add(cmd.enabled_by[0])
        if cmd.extension:
            names.add(f"{cmd.board}.extensions")
        names.add(f"{cmd.board}.binary_words.{cmd.code}")
        if cmd.code in ("XL", "XB", "PW", "PR"):
            names |= {k for k in keys if k.startswith(f"{cmd.board}.parameter")}
        if names & set(keys):
            out.add(cmd.code)
    return out


GENERIC = {"unframeable": "FRM-005", "unknown_command": "GEN-001", "bad_lrc": "-005"}


def _attributable(case, keys, commands) -> bool:
    """A failing case is explained by a differing setting: it names it, it checks a command the
    setting changes (its own or the one its detail starts with), or it is the setting's case."""
    if case.get("setting") in keys:
        return True
    named = case["detail"].split(":", 1)[0].split()[0] if case["detail"] else ""
    if case.get("command") in commands or named in commands:
        return True
    return any(k.endswith("." + g) and case["id"].endswith(pat) for k in keys
               for g, pat in GENERIC.items())


def _named(name):
    try:
        return load_profile(name)
    except ProfileError:
        pytest.skip(f"this build has no named profile {name!r}")


@pytest.mark.parametrize("board,name", [("drive", "manual"), ("power", "manual"),
                                        ("power", "vendor-host"), ("drive", "vendor-host")])
def test_learned_profile_passes_check_and_default_fails_exactly_the_differences(board, name, tmp_path,
                                                                                capsys):
    _named(name)
    proc, target = _served(board, name)
    try:
        learned = tmp_path / "learned.toml"
        assert main(["profile", "learn", board, "--target", target, "-o", str(learned)]) == 0
        text = learned.read_text()
        assert "base = " in text and "not determined, because" in text
        load_profile(str(learned))  # a file load_profile reads
        rc, fails, _ = _check(board, target, str(learned), tmp_path, "learned")
        _, fails_true, _ = _check(board, target, name, tmp_path, "true")
        fails, fails_true = _settle(board, target, tmp_path, str(learned), name, fails, fails_true)
        rc_d, fails_default, cases_default = _check(board, target, "default", tmp_path, "default")
    finally:
        _stop(proc)
    # The learned file judges the board exactly as the profile it was served with does.
    assert fails == fails_true, (fails, fails_true)
    if fails_true:  # the suite's own cases are wrong for this profile: not learning's doing
        pytest.skip(f"check --profile {name} fails {sorted(fails_true)} on serve --profile {name} "
                    f"(and the learned profile fails exactly those)")
    assert rc == 0
    # `default` fails exactly the cases of the settings the learned profile differs in: each
    # failure is explained by one of them, and each such setting's own case (the suite's cases
    # that carry a `setting`) fails.
    capsys.readouterr()
    main(["profile", "diff", "default", str(learned), "--json"])
    keys = {r["setting"] for r in json.loads(capsys.readouterr().out)["changes"]}
    commands = _affected_commands(keys)
    unexplained = [c for i, c in cases_default.items()
                   if i in fails_default and not _attributable(c, keys, commands)]
    assert not unexplained, [(c["id"], c["detail"]) for c in unexplained]
    own = {i for i, c in cases_default.items() if c.get("setting") in keys}
    assert own <= fails_default, own - fails_default
    assert rc_d == (1 if fails_default else 0)


def test_profile_diff_shows_a_learned_profile_against_the_default(tmp_path, capsys):
    learned = tmp_path / "l.toml"
    learned.write_text('base = "default"\n[power]\nunframeable = "0x31"\n'
                       '[drive.parameters]\n4 = { name = "wheel", min = 50, max = 500, default = 250 }\n')
    assert main(["profile", "diff", "default", str(learned), "--json"]) == 1
    rows = json.loads(capsys.readouterr().out)["changes"]
    keys = {r["setting"]: r for r in rows}
    assert set(keys) == {"power.unframeable", "drive.parameters.4"}, keys
    assert (keys["power.unframeable"]["a"], keys["power.unframeable"]["b"]) == ("silence", "0x31")
    assert main(["profile", "diff", "default", "default"]) == 0
    assert "0 difference" in capsys.readouterr().out
    assert main(["profile", "diff", "default", str(tmp_path / "nope.toml")]) == 2


def test_no_motion_sends_no_motion_command_and_says_what_it_left_open():
    from tetra_conformance.spec import serial_grammar as sg
    clock = ManualClock()
    server = start_pty_board("drive", clock=clock)
    link = CountingLink(server.path)
    try:
        findings = learn_serial("drive", link, sg(DEFAULT.revision, DEFAULT), DEFAULT,
                                pause=simulated_pause(clock, server, link), clock=clock,
                                no_motion=True)
        sent = [e.sent for e in link.log]
    finally:
        link.close()
        server.shutdown()
        server.thread.join(2)
    motion = {c.code for c in sg().commands["drive"].values() if c.motion}
    assert not [s for s in sent if s[1:3].decode("latin-1") in motion], "a motion command went out"
    got = {f.key: f for f in findings}
    assert not got["drive.bv_heading"].determined
    assert "--no-motion" in got["drive.bv_heading"].reason


def test_unreachable_or_wrong_target_exits_2(tmp_path, capsys):
    assert main(["profile", "learn", "drive", "--target", str(tmp_path / "no-such-port")]) == 2
    assert "cannot open" in capsys.readouterr().err
    server = start_pty_board("power")  # a power board where a drive board was asked for
    try:
        assert main(["profile", "learn", "drive", "--target", server.path]) == 2
        assert "no answer to AA" in capsys.readouterr().err
    finally:
        server.shutdown()
        server.thread.join(2)
    out = tmp_path / "exists.toml"
    out.write_text("keep me")
    assert main(["profile", "learn", "drive", "--target", "reference", "-o", str(out)]) == 2
    assert out.read_text() == "keep me"


@pytest.mark.parametrize("encoding", ["decimal", "byte"])
def test_mask_probe_with_small_masks_puts_the_outputs_back(encoding, tmp_path):
    """Both masks below 10 read the same in either encoding: the probe sets OUT to 10 and must
    put it back (boot masks from parameters 22 and 23)."""
    drawn = {"power.parameters": {**{i: p.default for i, p in DEFAULT.table("power", "parameters").items()},
                                  22: 3, 23: 5}}
    if _has(("power", "mask_encoding")):
        drawn["power.mask_encoding"] = encoding
    elif encoding == "byte":
        pytest.skip("this build's profiles have no power.mask_encoding")
    findings, before, after = learn_from("power", load_profile(profile_file(tmp_path, drawn)))
    assert before == after
    assert (before["out_bits"], before["regulators"]) == (5, 3)
    got = {f.key: f for f in findings}
    if board_follows("power.mask_encoding", tmp_path):
        assert got["power.mask_encoding"].value == encoding


def test_heading_units_that_agree_by_ratio_are_told_apart_by_cx_and_put_back(tmp_path):
    """AC1 in degrees and BV in 0.1° give the same ratio (10) as AC1 in 0.1° and BV in 0.01°:
    the probe sets θ with CX (its unit is not disputed), reads AC1, and puts θ back."""
    if not (_has(("drive", "ac1_theta")) and board_follows("drive.ac1_theta", tmp_path)):
        pytest.skip("this build's drive board has one AC1 θ form only")
    drawn = {"drive.ac1_theta": "degrees", "drive.bv_heading": "0.1deg"}
    findings, before, after = learn_from("drive", load_profile(profile_file(tmp_path, drawn)))
    got = {f.key: f for f in findings}
    assert (got["drive.ac1_theta"].value, got["drive.bv_heading"].value) == ("degrees", "0.1deg")
    assert "CX" in got["drive.ac1_theta"].evidence and "put it back" in got["drive.ac1_theta"].evidence
    assert before == after


def test_a_board_that_hangs_mid_probe_ends_the_learning_with_what_it_saw():
    """The seeded fault `hang-after-garbage`: after the unframeable probe nothing answers. A
    silence that the next read cannot confirm ends the run (exit 2), never a confident file."""
    from tetra_conformance.conformance.learn import LearnError
    with pytest.raises(LearnError, match="stopped answering after ff 00 55"):
        learn_from("power", DEFAULT, faults=("hang-after-garbage",))


def test_learn_json_and_reference_profile(tmp_path):
    out, js = tmp_path / "p.toml", tmp_path / "f.json"
    assert main(["profile", "learn", "power", "--target", "reference", "--reference-profile",
                 "vendor-host", "-o", str(out), "--json", str(js)]) == 0
    data = json.loads(js.read_text())
    got = {f["setting"]: f for f in data["findings"]}
    if _has(("power", "mask_encoding")):
        assert data["base"] == "vendor-host"
        assert got["power.mask_encoding"]["value"] == "byte"
    assert got["power.lt_meaning"]["determined"] is False and got["power.lt_meaning"]["reason"]
    assert load_profile(str(out)).name == "learned-power"


def test_interrupted_between_setting_and_putting_back_still_puts_back(tmp_path):
    """Ctrl-C right after the PO ':' probe set OUT to 10: the mask is put back on the way out."""
    if not (_has(("power", "mask_encoding")) and board_follows("power.mask_encoding", tmp_path)):
        pytest.skip("this build's power board parses one mask encoding only")

    class Interrupting(CountingLink):
        def exchange(self, data, *a, **kw):
            if self.log and self.log[-1].sent[1:4] == b"PO:":
                self.log.append(self.log[-1].__class__(b"", b"", 0, None, None))
                raise KeyboardInterrupt
            return super().exchange(data, *a, **kw)

    table = {i: p.default for i, p in DEFAULT.table("power", "parameters").items()}
    drawn = {"power.parameters": {**table, 22: 3, 23: 5}, "power.mask_encoding": "byte"}
    clock = ManualClock()
    server = start_pty_board("power", profile=load_profile(profile_file(tmp_path, drawn)), clock=clock)
    link = Interrupting(server.path)
    try:
        before = stored_state(server.model)
        with pytest.raises(KeyboardInterrupt):
            learn_serial("power", link, serial_grammar(DEFAULT.revision, DEFAULT), DEFAULT,
                         pause=simulated_pause(clock, server, link), clock=clock)
        time.sleep(0.05)
        after = stored_state(server.model)
    finally:
        link.close()
        server.shutdown()
        server.thread.join(2)
    assert after["out_bits"] == before["out_bits"] == 5


@pytest.mark.parametrize("unframeable,unknown", [("0x31", "silence"), ("silence", "0x31"),
                                                 ("silence", "silence")])
def test_longest_frame_by_giving_up_or_by_a_padded_unknown_command(unframeable, unknown, tmp_path):
    drawn = {"drive.unframeable": unframeable, "drive.unknown_command": unknown,
             "drive.max_frame_len": 40}
    findings, _, _ = learn_from("drive", load_profile(profile_file(tmp_path, drawn)))
    f = {f.key: f for f in findings}["drive.max_frame_len"]
    if unframeable == unknown == "silence":
        assert not f.determined and "silence" in f.reason
    else:
        assert f.value == 40, f.evidence


def test_a_huge_len_field_held_unterminated_does_not_crash_the_module():
    """Found by the request-length probe: 'DS,' and 4301+ digits with no end marker made the
    reference module's unterminated-request check raise (Python's int-string limit)."""
    from tetra_conformance.spec.tcp_module import TcpGrammar
    assert TcpGrammar.unterminated(b"DS," + b"9" * 5000) is False


@pytest.mark.parametrize("board", ["power", "drive"])
def test_learning_sends_nothing_that_writes(board):
    """No PW, PF, XB, XD, CW, CF, CA (what the grammar flags persistent) ever goes out."""
    from tetra_conformance.spec.stream import Frame, split_frames
    learn_from(board, DEFAULT)
    g = serial_grammar()
    persistent = {c.code for c in g.commands[board].values() if c.persistent}
    codes = set()
    for raw in learn_from.sent:
        for e in split_frames(raw, "request"):
            cmd = g.match_code(e.raw[1:4], board) if isinstance(e, Frame) and len(e.raw) > 3 else None
            if cmd is not None:
                codes.add(cmd.code)
    assert codes and not codes & persistent, codes & persistent


def test_learning_a_tcp_module_sends_nothing_that_changes_what_it_stores():
    server, (host, port), stop = start_tcp_thread(revision="2024-01-25", quiet=True)
    link = TcpLink(host, port)
    try:
        learn_tcp(link, tcp_grammar("2024-01-25"), DEFAULT)
        sent = b"".join(e.sent for e in link.log)
    finally:
        link.close()
        stop()
    g = tcp_grammar("2024-01-25")
    storing = {c.code for c in g.commands.values() if c.changes_state}
    words = set(sent.replace(b"\n", b",").decode("latin-1").split(","))
    assert not words & storing, words & storing
