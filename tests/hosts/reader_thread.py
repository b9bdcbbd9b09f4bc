"""Correct host: a reader thread reads whatever arrives (`read(in_waiting or 1)`) and hands it
over a queue; the main thread sends a request and waits for its whole answer from the queue."""
import queue
import sys
import threading

import serial

from host_session import Answer, args, finish, session

board, port = args()
s = serial.Serial(port, 115200, timeout=0.1)
got: queue.Queue = queue.Queue()
stop = threading.Event()


def reader():
    while not stop.is_set():
        data = s.read(s.in_waiting or 1)
        if data:
            got.put(data)


t = threading.Thread(target=reader, daemon=True)
t.start()
answers = []
for req in session(board):
    s.write(req.raw)
    a = Answer(board, req)
    while not a.done:
        try:
            a.feed(got.get(timeout=0.1))
        except queue.Empty:
            pass
    answers.append(a)
stop.set()
t.join()
s.close()
sys.exit(finish(answers))
