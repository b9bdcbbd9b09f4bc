"""The power board model keeps its FIFOs on the clock it is given, whatever that clock reads."""
from __future__ import annotations

from tetra_conformance.conformance.reference_impl import power_board
from tetra_conformance.conformance.reference_impl.serial_server import make_board

PI = bytes.fromhex("02 50 49 03 1a")
DAYS = 10 * 86400.0


def test_a_board_made_at_zero_and_first_asked_days_later_fills_its_fifos_once(monkeypatch):
    """Made at time 0 and served on a host's monotonic clock (days since boot): it stepped one
    sample at a time through the whole gap (1.7 M steps at 10 days; 0.3 s of CPU at 10 h up,
    seconds under load: `profile learn` in the tests got no answer to its first PI). Only the
    last FIFO_LEN samples can stay, so only those are pushed; the next are due on time."""
    pushed = []
    real = power_board.PowerBoard._push
    monkeypatch.setattr(power_board.PowerBoard, "_push",
                        staticmethod(lambda log, value: pushed.append(1) or real(log, value)))
    board = make_board("power", now=0.0)
    board.receive(PI, DAYS)
    assert board.poll(DAYS)   # answered
    assert len(pushed) <= 2 * power_board.FIFO_LEN
    assert len(board.current_log) == len(board.voltage_log) == power_board.FIFO_LEN
    assert DAYS < board._next_current <= DAYS + 1.0 and DAYS < board._next_voltage <= DAYS + 0.5


def test_samples_still_come_one_per_period_on_a_running_clock():
    board = make_board("power", now=0.0)
    for k in range(1, 41):
        board.advance(k * 0.25)   # 10 s: 10 current samples, 20 voltage samples
    assert len(board.current_log) == 10 and len(board.voltage_log) == 20
