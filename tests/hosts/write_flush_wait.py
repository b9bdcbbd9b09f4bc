"""Correct host: write, flush (tcdrain), wait 10 ms, then read the whole frame: up to its ETX,
then the LRC. Only for answers that hold no ETX before their own."""
import sys
import time

import serial

from tetra_conformance.spec.framing import ETX_B

from host_session import Answer, args, finish, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
answers = []
for req in session(board, etx_only=True):
    s.write(req.raw)
    s.flush()
    time.sleep(0.01)
    a = Answer(board, req)
    a.feed(s.read_until(ETX_B))
    a.feed(s.read(1))
    answers.append(a)
s.close()
sys.exit(finish(answers))
