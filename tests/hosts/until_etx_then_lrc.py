"""Correct host: read an answer up to its ETX (`read_until`), then its LRC (`read(1)`). That is
only right for answers that hold no ETX before their own, so this host sends only those."""
import sys

import serial

from tetra_conformance.spec.framing import ETX_B

from host_session import Answer, args, finish, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
answers = []
for req in session(board, etx_only=True):
    s.write(req.raw)
    a = Answer(board, req)
    a.feed(s.read_until(ETX_B))
    a.feed(s.read(1))
    answers.append(a)
s.close()
sys.exit(finish(answers))
