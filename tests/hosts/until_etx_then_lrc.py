"""Correct host: read an answer up to its ETX (`read_until`), then its LRC (`read(1)`). That is
only right for answers that hold no ETX before their own, so this host sends only those.

A read_until cut short by the port's timeout (1 s since it began: a host descheduled that long
under load) is read on to the ETX, and the LRC read until it comes: giving up with part of an
answer in hand and sending the next request would really leave the rest unread."""
import sys

import serial

from host_session import Answer, args, finish, read_to_etx_then_lrc, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
answers = []
for req in session(board, etx_only=True):
    s.write(req.raw)
    a = Answer(board, req)
    read_to_etx_then_lrc(s, a)
    answers.append(a)
s.close()
sys.exit(finish(answers))
