"""The reference boards over real pseudo-terminals with pyserial, and their time behaviour with
an injected clock."""
import json

import pytest
from hypothesis import given, settings, strategies as st

from boards import G, PtyClient, Sim


@pytest.fixture
def drive():
    c = PtyClient("drive")
    yield c
    c.close()


@pytest.fixture
def power(tmp_path):
    c = PtyClient("power", state_dir=tmp_path)
    yield c
    c.close()


DOCUMENTED = {  # request vector -> response vector it gets in the manual
    "drive status read": "drive status idle",
    "error reset": "bare OK", "position mode": "bare OK", "servo on": "bare OK",
    "io status read": "io status all off",
}


# The manual's examples come from different sequences; motion needs its mode and the servo on.
PREAMBLE = {"BD": (("CZ", (0, 0)), ("DB", (1, 1))), "BH": (("CZ", (0, 0)), ("DB", (1, 1))),
            "BE": (("CZ", (1, 1)), ("DB", (1, 1))), "AA": (("DB", (0, 0)),)}


def test_every_manual_request_gets_its_documented_answer(vectors, tmp_path):
    # The manual's examples are the manual's reading: its profile (AA idle error 0x32, §8).
    from tetra_conformance.spec import load_profile
    by_name = {v["name"]: v for v in vectors["serial"]}
    clients = {b: PtyClient(b, state_dir=tmp_path / b, profile=load_profile("manual"))
               for b in ("power", "drive")}
    try:
        for v in vectors["serial"]:
            if v["direction"] != "request" or v["expect"]["command"] == "BV":
                continue
            c = clients[v["board"]]
            for code, vals in PREAMBLE.get(v["expect"]["command"], ()):
                assert c.send(code, *vals).flag == 0x30
            reply = c.exchange_raw(bytes.fromhex(v["hex"]))
            d = G.decode(reply, v["board"], v["expect"]["command"])
            assert d.ok, (v["name"], d.errors)
            if v["name"] in DOCUMENTED:
                assert reply == bytes.fromhex(by_name[DOCUMENTED[v["name"]]]["hex"]), v["name"]
            elif v["expect"]["command"] == "PN":
                assert d.kind == "binary" and len(d.values) == 5
            else:
                assert d.flag == 0x30, v["name"]
    finally:
        for c in clients.values():
            c.close()


def test_bv_over_the_pty_and_the_estop_reply(drive):
    assert drive.send("CZ", 1, 1).flag == 0x30 and drive.send("DB", 1, 1).flag == 0x30
    d = drive.send("BV", -500, 500)
    assert d.kind == "bv" and d.flag == 0x30 and len(d.raw) == 16
    drive.server.post_event("estop", "on")
    reply = drive.exchange_raw(bytes.fromhex("02 42 56 81 f4 01 f4 03 97"))
    assert reply == bytes.fromhex("02 32 03 31")
    assert drive.send("AA").fields["estop"] == 1


def test_manual_sequence_move_1m_then_turn_90(drive):
    for code, vals in (("CG", ()), ("CZ", (0, 0)), ("DB", (1, 1)), ("BD", (0, 0, 10000))):
        assert drive.send(code, *vals).flag == 0x30
    drive.clock.advance(10)
    pos = drive.send("AC1").fields
    assert pos == {"x": 0.0, "y": 1000.0, "theta": 900.0}  # θ in 0.1° (§8)
    assert drive.send("BD", 2, 0, 9000).flag == 0x30
    drive.clock.advance(10)
    pos = drive.send("AC1").fields
    assert pos["theta"] == 1800.0 and pos["y"] == 1000.0
    enc = drive.send("AC0").fields
    assert enc["left"] < enc["right"]  # a left turn runs the right wheel further


def test_manual_sequence_velocity_mode_320_then_stop(drive):
    drive.send("DB", 1, 1)
    assert drive.send("BE", 320, 320).flag == 0x30  # position mode: accepted, moves nothing
    drive.clock.advance(1)
    assert drive.send("AC1").fields["y"] == 0.0
    drive.send("CZ", 1, 1)
    drive.send("BE", 320, 320)
    drive.clock.advance(1)
    assert drive.send("AC1").fields["y"] == pytest.approx(320.0, abs=0.2)
    drive.send("BE", 0, 0)
    drive.clock.advance(1)
    assert drive.send("AC1").fields["y"] == pytest.approx(320.0, abs=0.2)
    assert drive.send("AA").fields["direction"] == 0


def test_manual_sequence_pe63_then_pi(power):
    assert power.send("PO", 5).flag == 0x30
    assert power.send("PE", 63).flag == 0x30
    assert power.send("PI").fields == {"in_bits": 0, "out_bits": 5}
    power.server.post_event("in", "0x81")
    power.send("PI")  # the event is applied between frames
    assert power.send("PI").fields["in_bits"] == 0x81


def test_parameters_survive_pf_and_a_restart(tmp_path):
    a = Sim("power", state_dir=tmp_path)
    assert a.send("PW", 24, 290).flag == 0x30
    assert a.send("PW", 24, 400).flag == 0x32  # outside 240..300
    b = Sim("power", state_dir=tmp_path)
    assert b.send("PR").fields["param_24"] == 279  # PW without PF is lost
    a.send("PF")
    c = Sim("power", state_dir=tmp_path)
    assert c.send("PR").fields["param_24"] == 290
    assert json.loads((tmp_path / "power-parameters.json").read_text())["parameters"]["24"] == 290


def test_drive_parameters_xb_xl_xd(tmp_path):
    s = Sim("drive", state_dir=tmp_path)
    assert s.send("XL", 5).fields["value"] == 438
    assert s.send("XB", 5, 377).flag == 0x30
    s.send("DB", 1, 1)
    assert s.send("XD").flag == 0x32  # refused with the servo on
    s.send("DB", 0, 0)
    assert s.send("XD").flag == 0x34
    assert Sim("drive", state_dir=tmp_path).send("XL", 5).fields["value"] == 377
    assert s.send("XL", 99).flag == 0x32  # no such parameter


def test_cx_only_with_servo_off():
    s = Sim("drive")
    s.send("DB", 1, 1)
    assert s.send("CX", 10000, 20000, 450).flag == 0x32
    s.send("DB", 0, 0)
    assert s.send("CX", 10000, 20000, 450).flag == 0x30
    assert s.send("AC1").fields == {"x": 1000.0, "y": 2000.0, "theta": 450.0}  # 0.1° (§8)


def test_watchdog_stops_the_wheels_after_parameter_30():
    s = Sim("drive")
    s.send("CZ", 1, 1), s.send("DB", 1, 1), s.send("BE", 100, 100)
    s.tick(1.9)
    assert s.model.moving()
    s.tick(0.2)
    assert not s.model.moving()
    assert s.send("AC1").fields["y"] == pytest.approx(200.0, abs=0.1)  # exactly 2.000 s of motion


def test_fifos_fill_on_the_clock_and_ir_erases():
    s = Sim("power")
    s.tick(10.2)
    cur = s.send("IC").values
    volt = s.send("IV").values
    assert len(cur) == 500 and sum(1 for w in cur if w) == 10
    assert sum(1 for w in volt if w) == 20
    s.send("IR")
    assert not any(s.send("IC").values)


def test_sonar_changes_while_enabled_and_is_stale_while_disabled():
    s = Sim("power")
    assert s.send("PN").values == (0, 0, 0, 0, 0)
    s.send("PS", 1)
    s.tick(0.3)
    a = s.send("PN").values
    s.tick(0.3)
    b = s.send("PN").values
    assert a != b
    s.send("PS", 0)
    s.tick(1)
    assert s.send("PN").values == s.send("PN").values


def test_estop_blocks_motion_and_bumpers_show_in_aa():
    s = Sim("drive")
    s.send("CZ", 1, 1), s.send("DB", 1, 1)
    s.model.event("estop", "on")
    assert s.send("BE", 100, 100).flag == 0x32
    assert s.send("BV", 100, 100).raw == bytes.fromhex("02 32 03 31")
    s.model.event("estop", "off")
    s.model.event("bumper", "1", "on")
    assert s.send("AA").fields["bumpers_4_1"] == 1


def test_unknown_command_and_bad_lrc_get_0x31():
    s = Sim("drive")
    assert s.raw(b"\x02ZZ\x03" + bytes([0x5A ^ 0x5A ^ 0x03])) == bytes.fromhex("02 31 03 32")
    assert s.raw(bytes.fromhex("02 43 47 03 08")) == bytes.fromhex("02 31 03 32")
    assert s.raw(b"\x02BEx;1\x03" + bytes([G.decode(b"\x02BEx;1\x03\x00").raw[-1]])) != b""


def test_extension_commands_only_when_the_profile_enables_them(tmp_path):
    from tetra_conformance.spec import load_profile
    assert Sim("power", profile=load_profile("manual")).send("VR").flag == 0x31
    assert Sim("power").send("VR").kind == "binary"  # the default answers them (§8)
    p = tmp_path / "ext.toml"
    p.write_text("base = \"manual\"\n[power]\nextensions = true\n")
    assert Sim("power", profile=load_profile(p)).send("VR").kind == "binary"


def test_every_enabled_command_has_a_handler():
    from tetra_conformance.spec import load_profile
    from tetra_conformance.conformance.reference_impl.serial_server import make_board
    for board in ("power", "drive"):
        m = make_board(board)
        for cmd in G.commands[board].values():
            assert hasattr(m, "cmd_" + cmd.code), cmd.code


@settings(max_examples=80)
@given(st.binary(max_size=120), st.sampled_from(["power", "drive"]))
def test_any_bytes_leave_the_board_answering_the_next_valid_frame(junk, board):
    s = Sim(board)
    s.raw(junk, wait=0.3)
    s.tick(0.2)  # a pause longer than the inter-byte timeout, as a host's retry would have
    code = "AA" if board == "drive" else "PI"
    d = s.send(code)
    assert d is not None and d.ok and d.command == code
