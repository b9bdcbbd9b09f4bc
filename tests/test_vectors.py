"""Every byte-exact example of spec/vectors/seed-examples.json (copied from the project seed, with its sources) decodes as documented."""
import pytest

from tetra_conformance.spec import serial_grammar
from tetra_conformance.spec.tcp_module import tcp_grammar


def test_every_serial_vector_decodes(vectors):
    g = serial_grammar()
    assert len(vectors["serial"]) >= 27
    for v in vectors["serial"]:
        d = g.decode(bytes.fromhex(v["hex"]), v["board"])
        exp = v["expect"]
        assert d.lrc_ok, v["name"]
        assert not d.errors, (v["name"], d.errors)
        if "command" in exp:
            assert d.kind == "request"
            assert d.command == exp["command"], v["name"]
            assert list(d.values) == exp["values"], v["name"]
        if "kind" in exp:
            assert d.kind == exp["kind"], v["name"]
        if "flag" in exp:
            assert d.flag == exp["flag"], v["name"]
        if "payload" in exp:
            assert d.payload.decode() == exp["payload"], v["name"]
        if "words" in exp:
            assert list(d.values) == exp["words"], v["name"]


def test_aa_examples_decode_to_their_fields(vectors):
    g = serial_grammar()
    by_name = {v["name"]: bytes.fromhex(v["hex"]) for v in vectors["serial"]}
    idle = g.decode(by_name["drive status idle"], "drive", "AA").fields
    assert idle["bumpers_4_1"] == 0 and idle["estop"] == 0
    assert g.decode(by_name["drive status bumper 1"], "drive", "AA").fields["bumpers_4_1"] == 1
    assert g.decode(by_name["drive status E-stop"], "drive", "AA").fields["estop"] == 1


@pytest.mark.parametrize("name", ["sonar data", "io status all off"])
def test_binary_vectors_decode_as_their_command(vectors, name):
    v = next(v for v in vectors["serial"] if v["name"] == name)
    code = {"sonar data": "PN", "io status all off": "PI"}[name]
    d = serial_grammar().decode(bytes.fromhex(v["hex"]), "power", code)
    assert d.command == code and not d.errors


def test_every_tcp_vector_decodes(vectors):
    g = tcp_grammar()
    for v in vectors["tcp"]:
        d = g.decode(v["text"].encode())
        assert d.kind == v["direction"], v["name"]
        assert not d.errors, (v["name"], d.errors)
    assert g.decode(b"DS,6,STATUS,100,0,0,2,0,XX").fields["battery"] == 100
    assert g.decode(b"DS,2,SPEED,0.800,XX").fields["max_speed"] == 0.8
