"""Each construct adapter on its own, with hand-checked bytes and round trips."""
import construct as c
import pytest
from hypothesis import given, strategies as st

from tetra_conformance.spec.adapters import AsciiNibble, DecimalAscii, PaddedText, SignMagnitude
from tetra_conformance.spec.framing import _xor_fold, lrc

SM16 = SignMagnitude(c.Int16ub, 16)
SM32 = SignMagnitude(c.Int32ub, 32)


def test_sign_magnitude_is_not_twos_complement():
    assert SM16.build(-500) == b"\x81\xf4"
    assert SM16.build(500) == b"\x01\xf4"
    assert SM16.parse(b"\xfe\x0c") == -(0xFE0C & 0x7FFF)  # two's complement reads as another number


@given(st.integers(-32767, 32767))
def test_sign_magnitude_round_trip(v):
    assert SM16.parse(SM16.build(v)) == v


@given(st.integers(-(2**31 - 1), 2**31 - 1))
def test_sign_magnitude_32_round_trip(v):
    assert SM32.parse(SM32.build(v)) == v


def test_sign_magnitude_rejects_overflow():
    with pytest.raises(c.ConstructError):
        SM16.build(40000)


@given(st.integers(-10**9, 10**9))
def test_decimal_round_trip(v):
    d = DecimalAscii(c.GreedyBytes)
    assert d.parse(d.build(v)) == v


@pytest.mark.parametrize("bad", [b"", b"-", b"+5", b"1a", b" 5", b"5 "])
def test_decimal_rejects_bad_syntax(bad):
    with pytest.raises(c.ValidationError):
        DecimalAscii(c.GreedyBytes).parse(bad)


def test_decimal_zero_padded_width():
    assert DecimalAscii(c.Bytes(2), width=2).build(5) == b"05"
    with pytest.raises(c.ConstructError):
        DecimalAscii(c.Bytes(2), width=2).build(100)


def test_ascii_nibble():
    assert AsciiNibble(c.Byte).build(1) == b"\x31"
    assert AsciiNibble(c.Byte).parse(b"\x30") == 0
    with pytest.raises(c.ValidationError):
        AsciiNibble(c.Byte).parse(b"\x2c")


def test_padded_text():
    p = PaddedText(10, 1)
    assert p.build(56.6) == b"      56.6"
    assert p.parse(b"      56.6") == 56.6
    assert p.parse(b"     -12.0") == -12.0
    with pytest.raises(c.ValidationError):
        p.parse(b"       56.")
    assert PaddedText(10).parse(b"        -7") == -7


@given(st.binary(max_size=3000))
def test_lrc_fold_matches_loop(data):
    x = 0
    for b in data:
        x ^= b
    assert lrc(data) == x == _xor_fold(data)


def test_lrc_manual_example():
    assert lrc(b"\x43\x47\x03") == 0x07
