"""The grammar and the reference boards follow the default profile's reading of PROTOCOL.md §8,
and every other reading stays one setting away (spec/settings.py)."""
import pytest

from boards import Sim
from tetra_conformance.spec import load_profile, serial_grammar

DEFAULT, MANUAL, VENDOR = (load_profile(n) for n in ("default", "manual", "vendor-host"))


def _implied(v):
    """The profile a vector's source implies: the manual's examples read as the manual does,
    frames seen on real firmware as the default (the best estimate of shipped firmware)."""
    return MANUAL if v["source"].startswith("manual") else DEFAULT


def _decodes(v, profile):
    g = serial_grammar(profile.revision, profile)
    code = v["expect"].get("command")
    answer_to = {"sonar data": "PN", "io status all off": "PI"}.get(v["name"])
    if v["name"].startswith("drive status") and v["direction"] == "response":
        answer_to = "AA"
    d = g.decode(bytes.fromhex(v["hex"]), v["board"], answer_to)
    return d.ok and (code is None or (d.command == code and list(d.values) == v["expect"]["values"]))


def test_every_vector_decodes_under_the_profile_its_source_implies(vectors):
    for v in vectors["serial"]:
        assert _decodes(v, _implied(v)), v["name"]
        assert _decodes(v, DEFAULT), v["name"]  # and the default reads them all too


def test_under_vendor_host_only_the_decimal_masks_stop_decoding(vectors):
    failing = {v["name"] for v in vectors["serial"] if not _decodes(v, VENDOR)}
    # PE63: two digits, not one byte value+'0'; the manual's PN answer has 5 words, not the host's 6
    assert failing == {"all regulators on", "sonar data"}


def _ask(s, code, *values):
    return s.raw(s.model.grammar.encode_request(code, list(values), s.board))


def test_aa_idle_error_bytes_follow_the_profile():
    assert Sim("drive").send("AA").raw == bytes.fromhex("02 30 2c 30 2c 30 30 30 30 30 03 33")
    assert Sim("drive", profile=MANUAL).send("AA").raw == bytes.fromhex("02 30 2c 32 2c 32 30 30 30 30 03 33")


def test_bv_heading_and_ac1_theta_are_tenths_of_a_degree_by_default():
    s = Sim("drive")
    assert s.send("BV", 0, 0).fields["heading"] == 900
    assert _ask(s, "AC1")[2 + 20:2 + 30] == b"     900.0"
    m = Sim("drive", profile=MANUAL)
    assert m.send("BV", 0, 0).fields["heading"] == 9000
    assert _ask(m, "AC1")[22:32] == b"      90.0"


def test_one_setting_switches_one_reading_back(tmp_path):
    f = tmp_path / "fw.toml"
    f.write_text('[drive]\nac1_theta = "tenths-integer"\n')
    s = Sim("drive", profile=load_profile(f))
    assert _ask(s, "AC1")[22:32] == b"       900"
    assert s.send("AA").fields["left_error"] == 0x30  # everything else stays the default


def test_drive_pe_and_parameter_6():
    s = Sim("drive")
    assert _ask(s, "PE", 255) == bytes.fromhex("02 30 03 33") and s.model.charging_relay
    assert _ask(s, "PE", 127) == bytes.fromhex("02 30 03 33") and not s.model.charging_relay
    assert s.send("XB", 6, 1).flag == 0x30 and s.send("XL", 6).fields["value"] == 1
    m = Sim("drive", profile=MANUAL)
    assert m.raw(b"\x02PE255\x03" + bytes([0x50 ^ 0x45 ^ 0x32 ^ 0x35 ^ 0x35 ^ 0x03])) == bytes.fromhex("02 31 03 32")
    assert m.send("XL", 6).flag == 0x32  # no such parameter in the manual's table


def test_the_extension_set_is_answered_by_default():
    assert Sim("power").send("PV").kind == "binary"
    assert Sim("power", profile=MANUAL).send("PV").flag == 0x31


def test_bv_under_estop_field_by_default_full_frame_in_vendor_host():
    s = Sim("drive")
    s.model.event("estop", "on")
    assert _ask(s, "BV", 0, 0) == bytes.fromhex("02 32 03 31")
    v = Sim("drive", profile=VENDOR)
    v.model.event("estop", "on")
    raw = _ask(v, "BV", 0, 0)
    d = v.model.grammar.decode(raw, "drive", "BV")
    assert len(raw) == 16 and d.kind == "bv" and d.flag == 0x32 and d.ok and d.fields["emg"] == 1
    # a 16-byte E-stop frame is wrong where the field reading holds
    assert not s.model.grammar.decode(raw, "drive", "BV").ok


@pytest.mark.parametrize("mask", [0, 5, 10, 63, 255])
def test_mask_as_one_byte_under_vendor_host(mask):
    v = Sim("power", profile=VENDOR)
    raw = v.model.grammar.encode_request("PO", [mask], "power")
    assert raw[3] == (mask + 0x30) & 0xFF and len(raw) == 6
    assert v.raw(raw) == bytes.fromhex("02 30 03 33")
    assert v.send("PI").fields["out_bits"] == mask
    d = Sim("power")  # the default parses decimal digits: ':' is a syntax error there
    assert (d.raw(raw) == bytes.fromhex("02 30 03 33")) == (mask < 10)


def test_pn_words_and_lt_meaning():
    assert len(Sim("power").send("PN").values) == 5
    v = Sim("power", profile=VENDOR)
    d = v.model.grammar.decode(_ask(v, "PN"), "power", "PN")
    assert len(d.values) == 6 and d.ok
    s = Sim("power")
    assert _ask(s, "LT", 3) == bytes.fromhex("02 30 03 33") and s.model.leds["toggle_led"] == 3
    m = Sim("power", profile=MANUAL)
    assert _ask(m, "LT", 3) == bytes.fromhex("02 30 03 33") and m.model.leds["toggle_mask"] == 3


def test_masks_that_would_be_stx_or_etx_are_never_generated_as_one_byte():
    from tetra_conformance.fuzz.generate import SerialGenerator
    import random
    g = serial_grammar(VENDOR.revision, VENDOR)
    po = g.lookup("PO", "power")
    assert [ok({"mask": 210}) for _, ok in po.constraints] == [False]
    assert all(ok({"mask": 210}) for _, ok in serial_grammar(DEFAULT.revision, DEFAULT).lookup("PO", "power").constraints)
    gen = SerialGenerator(g, "power", VENDOR)
    rnd = random.Random(1)
    for _ in range(3000):
        assert gen.values(rnd, po)[0] not in (210, 211)
