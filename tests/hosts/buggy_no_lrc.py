"""Buggy host: reads each answer up to its ETX and never reads the LRC (the vendor reader's
mistake); its next read starts with the last answer's LRC. It sends, waits 20 ms, then reads.

--at-once: it reads right after sending instead. It then takes the stale LRC microseconds
after its request went out, usually before the board has even seen the request, and the pty
cannot show the order of the client's own read and write: clientcheck sees it only where the
board looks first (bench/clientcheck_corpus.py measures how often)."""
import sys
import time

import serial

from tetra_conformance.spec.framing import ETX_B

from host_session import args, session

board, port = args()
at_once = "--at-once" in sys.argv
s = serial.Serial(port, 115200, timeout=1)
for req in session(board, etx_only=True):
    s.write(req.raw)
    if not at_once:
        time.sleep(0.02)
    s.read_until(ETX_B)
s.close()
