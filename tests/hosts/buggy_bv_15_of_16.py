"""Buggy host: reads 15 bytes of BV's 16-byte answer (the LRC is left), twenty times, after the
setup BV needs (read whole). It sends, waits 20 ms, then reads; --at-once: it reads right
after sending (see buggy_no_lrc.py)."""
import sys
import time

import serial

from tetra_conformance.spec.procedures import sample_values, setup_steps

from host_session import args, grammar, read_whole

board, port = args()
at_once = "--at-once" in sys.argv
g = grammar()
bv = g.lookup("BV", board)
s = serial.Serial(port, 115200, timeout=1)
for code, values in setup_steps(bv.requires):
    read_whole(s, board, g.encode_request(code, list(values), board))
raw = g.encode_request(bv.code, sample_values(g, g.profile, bv, "mid"), board)
for _ in range(20):
    s.write(raw)
    if not at_once:
        time.sleep(0.02)
    s.read(bv.ok_reply_len - 1)
s.close()
