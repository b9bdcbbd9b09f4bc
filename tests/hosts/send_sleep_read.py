"""Correct host: send a request, sleep 50 ms, read what is waiting (`s.read(s.in_waiting)`);
sleep and read again until the answer is whole (a board may answer later than 50 ms)."""
import sys
import time

import serial

from host_session import Answer, args, finish, session

board, port = args()
s = serial.Serial(port, 115200, timeout=1)
answers = []
for req in session(board):
    s.write(req.raw)
    a = Answer(board, req)
    while not a.done:
        time.sleep(0.05)
        a.feed(s.read(s.in_waiting))
    answers.append(a)
s.close()
sys.exit(finish(answers))
