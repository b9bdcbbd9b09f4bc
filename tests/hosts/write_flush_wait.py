"""Correct host: write, flush (tcdrain), wait 10 ms, then read the whole frame: up to its ETX,
then the LRC. Only for answers that hold no ETX before their own.

pyserial's read_until gives up when the port's timeout (1 s) has passed since it began, even in
the middle of a frame: a host descheduled that long on a loaded machine got part of an answer
whose rest was waiting in its queue. Sending the next request then really leaves those bytes
unread (clientcheck was right to say so, and the host lost its next answers). So this host goes
on reading until the ETX came, then the LRC, until the answer is whole or its time is up."""
import sys
import time

import serial

from host_session import Answer, args, finish, read_to_etx_then_lrc, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
answers = []
for req in session(board, etx_only=True):
    s.write(req.raw)
    a = Answer(board, req)
    s.flush()
    time.sleep(0.01)
    read_to_etx_then_lrc(s, a)
    answers.append(a)
s.close()
sys.exit(finish(answers))
