"""Correct host: send a request, then read its answer one byte at a time (`s.read(1)`)."""
import sys

import serial

from host_session import Answer, args, finish, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
answers = []
for req in session(board):
    s.write(req.raw)
    a = Answer(board, req)
    while not a.done:
        a.feed(s.read(1))
    answers.append(a)
s.close()
sys.exit(finish(answers))
