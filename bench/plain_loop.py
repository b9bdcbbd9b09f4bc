"""The plain-Python framing loop, the yardstick of the decode figures: find ETX, XOR the LRC,
split the fields. Nothing of tetra-conformance is imported, so as a process it costs what a
hand-written loop does, start-up included.

    python bench/plain_loop.py FILE     # prints how many frames had a right LRC
"""
import sys


def reference_loop(data: bytes) -> int:
    """Find ETX, XOR the LRC, split the fields: the plain loop of ../PERF-NOTES.md."""
    pos, n, count = 0, len(data), 0
    while pos < n:
        etx = data.find(b"\x03", pos)
        if etx < 0 or etx + 1 >= n:
            break
        x = 0
        for b in data[pos + 1:etx + 1]:
            x ^= b
        if x == data[etx + 1]:
            body = data[pos + 1:etx]
            [int(v) for v in body[2:].split(b";") if v]
            count += 1
        pos = etx + 2
    return count


if __name__ == "__main__":
    with open(sys.argv[1], "rb") as f:
        print(reference_loop(f.read()))
