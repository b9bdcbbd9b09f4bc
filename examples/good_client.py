"""A well-behaved host program for the drive board: velocity mode first, one request at a time.
Run it against a reference board: tetra-conform clientcheck drive -- python examples/good_client.py {port}"""
import sys

import serial

from tetra_conformance.spec import StreamDecoder, serial_grammar

BAD = sys.argv[2] if len(sys.argv) > 2 else ""  # seeded misbehaviour for the tests
g = serial_grammar()
port = serial.Serial(sys.argv[1], 115200, timeout=1)


def ask(code, *values, raw=None):
    port.write(raw or g.encode_request(code, list(values)))
    dec = StreamDecoder("reply")
    if code == "BV":
        dec.expect(16)
    while True:
        chunk = port.read(1)
        if not chunk:
            return None
        for ev in dec.feed(chunk + port.read(port.in_waiting)):
            return ev


if BAD == "lrc":
    ask("CG", raw=b"\x02CG\x03\x08")
if BAD == "range":
    ask("BE", raw=g.encode_request("BE", [3000, 0]))
if BAD == "unknown":
    ask("ZZ", raw=b"\x02ZZ\x03\x03")
if BAD == "syntax":
    ask("BE", raw=b"\x02BE1x;0\x03" + bytes([0x42 ^ 0x45 ^ 0x31 ^ 0x78 ^ 0x3B ^ 0x30 ^ 0x03]))
if BAD != "no-mode":
    ask("CZ", 1, 1)
ask("DB", 1, 1)
ask("BE", 100, 100)
if BAD == "burst":
    port.write(g.encode_request("AA") + g.encode_request("AA"))
    port.read(24)
ask("BE", 0, 0)
ask("DB", 0, 0)
port.close()
