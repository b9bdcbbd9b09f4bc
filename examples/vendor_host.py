"""A host written to the vendor host's conventions (docs/PROTOCOL.md §8), for either board.

It builds and parses every frame itself (only pyserial, nothing from tetra_conformance), the way
the vendor's ROS drivers do, and calls every command they use:

  drive: setup CZ11, DB11, CX0;0;0 (the vendor's odometry reset right after the servo goes on),
         parameter writes and reads incl. 6 and 30, AA (error byte '0' = no error), AC0, AC1
         (θ read as 0.1°: atof x π/1800), BV (heading in 0.1°), PE255 / PE127 (charging relay),
         CG, BE, DB00;
  power: every read (PD, PQ, PA, PI, PN, PR, IC, IV) and the §4.2 set (PV, PB, VR, CS, CP, CL,
         CR, CD, LI, PC, CN, CC, CW + CF), PO / PE / Po / Pe with masks under 10 sent as one byte
         value + '0' (the same bytes as decimal digits below 10), PM, PS, LD, LT one LED id,
         PW + PF.

Unlike the vendor's code it reads every answer whole, LRC included, and decodes binary answers
by NUM. It keeps one vendor mistake on purpose: CX right after DB11, which a board that follows
the manual refuses with 0x32 (the odometry reset silently fails). clientcheck reports exactly that.

    tetra-conform clientcheck drive -- python examples/vendor_host.py drive {port}
    tetra-conform clientcheck power -- python examples/vendor_host.py power {port}

Prints one line per call (`ok`, `expected-refusal` or `FAIL`) and exits with the number of calls
that did not get what the vendor host expects.
"""
import math
import sys

import serial

STX, ETX = 0x02, 0x03


def lrc(data: bytes) -> int:
    x = 0
    for b in data:
        x ^= b
    return x


def request(body: bytes) -> bytes:
    return bytes([STX]) + body + bytes([ETX, lrc(body + bytes([ETX]))])


def sign_mag16(v: int) -> bytes:
    m = min(abs(v), 0x7FFF)
    return (m | (0x8000 if v < 0 else 0)).to_bytes(2, "big")


WAIT = 5.0  # s it waits for each piece of an answer: it judges what it gets, not how soon (a
            # loaded machine can hold a board up for a second; timing is `check`'s business)


class Port:
    def __init__(self, path):
        self.port = serial.Serial(path, 115200, timeout=WAIT)
        self.failures = 0

    def _read(self, n):
        data = self.port.read(n)
        if len(data) != n:
            raise TimeoutError(f"wanted {n} byte(s), got {len(data)}")
        return data

    def exchange(self, raw: bytes, fixed: int | None = None):
        """Write one request, read one whole answer: (kind, flag, payload)."""
        self.port.write(raw)
        head = self._read(2)
        if head[0] != STX:
            raise ValueError(f"answer starts 0x{head[0]:02X}, not STX")
        if head[1] < 0x30:  # binary: NUM_H NUM_L data ETX LRC, cut by NUM (§2.3)
            num = (head[1] << 8) | self._read(1)[0]
            rest = self._read(num + 2)
            data = rest[:num]
            if rest[num] != ETX or rest[num + 1] != lrc(data):
                raise ValueError("binary answer: bad ETX or LRC")
            return "binary", None, data
        flag = head[1]
        if fixed is not None and flag == 0x30:  # fixed-length answers may hold 0x03 (BV, AA)
            rest = self._read(fixed - 2)
        else:
            rest = b""
            while not rest.endswith(bytes([ETX])):
                rest += self._read(1)
            rest += self._read(1)
        body = bytes([flag]) + rest[:-1]
        if rest[-1] != lrc(body):
            raise ValueError("answer: bad LRC")
        return "ascii", flag, rest[:-2]

    def call(self, label, body, want=0x30, fixed=None, check=None):
        """`body` is the command and its data (framed here), or a whole frame (BV)."""
        raw = body if body[:1] == bytes([STX]) else request(body)
        try:
            kind, flag, payload = self.exchange(raw, fixed)
        except (TimeoutError, ValueError) as exc:
            return self._verdict(label, False, str(exc))
        ok = (kind == "binary") if want == "binary" else (flag == want)
        why = f"{kind} flag={'0x%02X' % flag if flag is not None else '-'} {len(payload)} byte(s)"
        if ok and check is not None:
            problem = check(payload)
            if problem:
                ok, why = False, problem
        if ok and want == 0x32:
            print(f"expected-refusal {label}: {why} (the vendor host's CX right after DB11)")
            return payload
        return self._verdict(label, ok, why, payload)

    def _verdict(self, label, ok, why, payload=None):
        print(f"{'ok' if ok else 'FAIL'} {label}: {why}")
        self.failures += not ok
        return payload


def words(data: bytes) -> list:
    return [int.from_bytes(data[i:i + 2], "big") for i in range(0, len(data) - 1, 2)]


def one_byte_mask(code: str, mask: int) -> bytes:
    """The vendor power driver's mask encoding: one raw byte, value + '0' (§8)."""
    return code.encode() + bytes([(mask + 0x30) & 0xFF])


def drive(p: Port):
    p.call("CZ11 velocity mode", b"CZ11")
    p.call("DB11 servo on", b"DB11")
    p.call("CX0;0;0 odometry reset after DB11", b"CX0;0;0", want=0x32)  # the deliberate mistake
    for pid, value in ((6, 0), (30, 2000), (5, 438), (4, 203)):
        p.call(f"XB{pid:02d}{value}", f"XB{pid:02d}{value}".encode())
        p.call(f"XL{pid}", f"XL{pid}".encode(),
               check=lambda pl, v=value: None if pl.strip() == str(v).encode() else f"read back {pl!r}")

    def aa_no_error(pl):
        if len(pl) != 8:
            return f"AA payload {len(pl)} bytes"
        if pl[1] != ord("0") or pl[3] != ord("0"):  # the vendor's node: '0' is no error
            return f"motor error bytes 0x{pl[1]:02X} 0x{pl[3]:02X}: the vendor host would send CG + DB11"
        return None
    p.call("AA status, error bytes '0'", b"AA", fixed=12, check=aa_no_error)
    p.call("AC0 encoders", b"AC0")

    def theta_tenths(pl):
        theta = float(pl[20:30]) * math.pi / 1800  # the vendor's atof x π/1800
        return None if abs(theta - math.pi / 2) < 1e-6 else f"θ {pl[20:30]!r} is not 90° in 0.1°"
    p.call("AC1 coordinates, θ in 0.1°", b"AC1", check=theta_tenths)

    def bv_heading(pl):
        heading = int.from_bytes(pl[8:10], "big")  # x, y are pl[0:8], sign-magnitude
        return None if heading == 900 else f"heading {heading}, expected 900 (90° in 0.1°)"
    p.call("BV 0 0, heading 900 (0.1°)", bv(0, 0), fixed=16, check=bv_heading)
    p.call("BV 100 100", bv(100, 100), fixed=16)
    p.call("BV 0 0, heading still 900", bv(0, 0), fixed=16, check=bv_heading)
    p.call("BE0;0", b"BE0;0")
    p.call("PE255 charging relay on", b"PE255")
    p.call("PE127 charging relay off", b"PE127")
    p.call("CG clear errors", b"CG")
    p.call("DB00 servo off", b"DB00")


def bv(left: int, right: int) -> bytes:
    """BV's 9-byte binary request (§2.4): speeds as 16-bit sign-magnitude."""
    body = b"BV" + sign_mag16(left) + sign_mag16(right) + bytes([ETX])
    return bytes([STX]) + body + bytes([lrc(body)])


def power(p: Port):
    for code, n in (("PD", None), ("PQ", 10), ("PA", 8), ("PI", 2), ("PN", None), ("PR", 32),
                    ("IC", 500), ("IV", 500), ("PV", 6), ("VR", 8), ("CL", 1), ("CR", 21), ("CD", 14)):
        p.call(f"{code} read", code.encode(), want="binary",
               check=None if n is None else
               (lambda pl, n=n, c=code: None if len(words(pl)) == n else f"{c}: {len(words(pl))} words"))
    p.call("PB bumper bits", b"PB", fixed=6)
    p.call("CS conveyor state", b"CS", fixed=7)
    p.call("CP conveyor sensors", b"CP", fixed=7)
    for mask in (5, 0, 9):
        p.call(f"PO mask {mask} as one byte", one_byte_mask("PO", mask))
    p.call("PI after PO9", b"PI", want="binary",
           check=lambda pl: None if words(pl)[1] == 9 else f"OUT bits {words(pl)[1]}, expected 9")
    for mask in (7, 3):
        p.call(f"PE mask {mask} as one byte", one_byte_mask("PE", mask))
    p.call("Po0;1", b"Po0;1")
    p.call("Pe2;1", b"Pe2;1")
    p.call("PM1 wheel relay on", b"PM1")
    p.call("PS1 sonar on", b"PS1")
    p.call("LD50;5;100;3;20", b"LD50;5;100;3;20")
    p.call("LT3 one LED id", b"LT3")
    p.call("LI1;50 one light", b"LI1;50")
    p.call("PC1 charging ready", b"PC1")
    p.call("CN0 conveyor stop", b"CN0")
    p.call("CC0 conveyor manual stop", b"CC0")
    p.call("CW0;0 conveyor parameter", b"CW0;0")
    p.call("CF conveyor save", b"CF")
    p.call("PW24;279", b"PW24;279")
    p.call("PF save", b"PF")


def main(argv):
    if len(argv) != 3 or argv[1] not in ("drive", "power"):
        print("usage: vendor_host.py drive|power PORT", file=sys.stderr)
        return 2
    p = Port(argv[2])
    try:
        (drive if argv[1] == "drive" else power)(p)
    finally:
        p.port.close()
    print(f"{p.failures} call(s) did not get what the vendor host expects")
    return min(p.failures, 1)


if __name__ == "__main__":
    sys.exit(main(sys.argv))
