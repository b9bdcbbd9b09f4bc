"""The evidence behind one-request-at-a-time and reply-left-unread (conformance/link_evidence.py),
sans-I/O: what the link showed is handed in as LinkSamples, time is injected.

The property tests run the reference drive board's model and a checker against a simulated
pty whose two queues behave as the kernel's do (a write appends, a read takes from the front,
a count is the length), with every interleaving of board and host Hypothesis chooses and any
reading speed: a correct host is never flagged, and a host that leaves an answer's last byte
is flagged exactly where the queue showed it when the request came."""
from __future__ import annotations

from hypothesis import HealthCheck, given, settings, strategies as st

from tetra_conformance.conformance.clientcheck import ClientChecker
from tetra_conformance.conformance.reference_impl.drive_board import DriveBoard
from tetra_conformance.conformance.reference_impl.pty_queues import LinkSample
from tetra_conformance.spec import load_profile, serial_grammar
from tetra_conformance.spec import strategies as gs
from tetra_conformance.spec.exchange import SerialJudge
from tetra_conformance.spec.rules import Rule

PROFILE = load_profile("default")
G = serial_grammar(PROFILE.revision, PROFILE)
JUDGE = SerialJudge(G, "drive", PROFILE)
LINK_RULES = {Rule.ONE_REQUEST_AT_A_TIME, Rule.REPLY_LEFT_UNREAD}
ANSWER = G.encode_reply(G.lookup("CG", "drive"))  # a bare OK, as the board answers CG


def req(code, *values):
    return G.encode_request(code, list(values), "drive")


def checker():
    return ClientChecker("drive", G, link_name="this pty")


def rules(c):
    return [v.rule for v in c.violations]


# --- what each kind of evidence says ------------------------------------------------------------

def test_bytes_waiting_when_the_request_came_are_reported_with_how_they_were_seen():
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    c.observe(0.001, "tx", ANSWER, link=LinkSample(board_unread=0, quiet_since=0.0005))
    c.observe(0.200, "rx", req("CG"), link=LinkSample(client_unread=1, quiet_since=0.19))
    assert rules(c) == [Rule.REPLY_LEFT_UNREAD]
    v = c.violations[0].to_json()
    assert v["observed"]["how"] == "client-input-queue"
    assert "1 byte(s) of the answer to CG" in v["detail"] and "never read the LRC" in v["detail"]


def test_reading_slowly_is_allowed():
    """Bytes unread for a long while, all read before the next request: nothing to report."""
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    c.observe(0.001, "tx", ANSWER, link=LinkSample(board_unread=0, quiet_since=0.0005))
    c.observe(9.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=8.99))
    assert c.violations == [] and c.checks()[1]["status"] == "checked"


def test_bytes_of_a_late_answer_do_not_count():
    """The board answered later than its response timeout: a client may have given up on it."""
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    c.observe(0.150, "tx", ANSWER, link=LinkSample(board_unread=0, quiet_since=0.14))
    c.observe(0.300, "rx", req("CG"), link=LinkSample(client_unread=4, quiet_since=0.29))
    assert c.violations == []


def test_an_answer_whose_write_was_held_up_past_the_timeout_does_not_count():
    """The board decided at once but its write was done only 1.5 s later (held up by a loaded
    machine): the client may have given up on it; the write counts from when it was done."""
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    c.observe(1.500, "tx", ANSWER, link=LinkSample(board_unread=0, quiet_since=-0.001,
                                                   write_began=0.001))
    c.observe(1.600, "rx", req("CG"), link=LinkSample(client_unread=4, quiet_since=1.59))
    assert c.violations == []


def test_a_violation_says_what_the_boards_clock_saw():
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    c.observe(0.002, "tx", ANSWER, link=LinkSample(board_unread=0, quiet_since=-0.001,
                                                   write_began=0.0015))
    c.observe(0.250, "rx", req("CG"), link=LinkSample(client_unread=1, quiet_since=0.24))
    seen = c.violations[0].to_json()["observed"]["seen"]
    assert seen["client_queue"] == 1 and seen["unread"] == 1 and seen["response_timeout_ms"] == 100
    assert abs(seen["request_read_s_after_answer"] - 0.248) < 1e-9
    (answer,) = seen["answers"]
    assert answer["to"] == ["CG"] and answer["bytes"] == len(ANSWER) and answer["unread"] == 1
    assert answer["written_after_request_ms"] == 2.0 and answer["write_took_ms"] == 0.5
    assert answer["written_after_last_empty_look_ms"] == 3.0
    assert "written that answer 2 ms after reading its request" in c.violations[0].detail


def test_a_watched_board_hands_over_a_write_once_it_is_done():
    """serial_server stamps a watched write when it is done: a board held up between deciding
    to answer and writing is seen late (a write stalled 1.5 s here, on an injected clock)."""
    from tetra_conformance.conformance.reference_impl.serial_server import SerialServer
    now = [0.0]
    seen = []
    server = SerialServer(DriveBoard(profile=PROFILE, now=0.0), clock=lambda: now[0],
                          observer=lambda t, d, b, link=None: seen.append((t, d, link)))
    server.watch_link()  # no pty: only the times are handed over
    server.model.receive(req("CG"), 0.0)

    def stalled_write(data):
        now[0] += 1.5

    server._flush(stalled_write)
    ((t, direction, link),) = seen
    assert direction == "tx" and t == 1.5 and link.write_began == 0.0


def test_bytes_written_after_the_request_had_come_do_not_count():
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    # the next request was already waiting when the board answered: one-request-at-a-time, once
    c.observe(0.001, "tx", ANSWER, link=LinkSample(board_unread=5, quiet_since=-0.001))
    c.observe(0.002, "rx", req("CG"), link=LinkSample(client_unread=4, quiet_since=-0.001))
    assert rules(c) == [Rule.ONE_REQUEST_AT_A_TIME]
    assert c.violations[0].observed.how == "board-input-queue"


def test_two_requests_in_one_read():
    c = checker()
    c.observe(0.0, "rx", req("CG") + req("AA"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    assert rules(c) == [Rule.ONE_REQUEST_AT_A_TIME] and c.violations[0].observed.how == "same-read"


def test_a_request_after_the_board_kept_the_client_waiting_its_timeout_is_excused():
    """No answer for longer than the response timeout: a client may give up and send on."""
    c = checker()
    c.observe(0.000, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=-0.001))
    c.observe(0.150, "rx", req("CG"), link=LinkSample(client_unread=0, quiet_since=0.14))
    assert c.violations == []
    c.observe(0.160, "rx", req("AA"), link=LinkSample(client_unread=0, quiet_since=0.155))
    assert rules(c) == [Rule.ONE_REQUEST_AT_A_TIME] and c.violations[0].observed.how == "no-answer-yet"


def test_a_request_the_board_does_not_answer_is_no_reason_to_wait():
    """A bad LRC the profile answers with silence: nothing is owed, the next may come at once."""
    p = load_profile("vendor-host")
    g = serial_grammar(p.revision, p)
    if SerialJudge(g, "drive", p).expected_answer(req("CG")[:-1] + b"\0").answers:
        return  # this profile answers a bad LRC: nothing to show here
    c = ClientChecker("drive", g)
    c.observe(0.0, "rx", req("CG")[:-1] + b"\0" + req("AA"), link=LinkSample(client_unread=0))
    assert Rule.ONE_REQUEST_AT_A_TIME not in rules(c)


def test_a_queue_that_could_not_be_counted_is_reported_not_checked_with_why(tmp_path):
    import os
    from tetra_conformance.conformance.reference_impl.pty_queues import PtyQueues
    master, slave = os.openpty()
    try:
        q = PtyQueues(master, str(tmp_path / "gone"))  # a slave that cannot be opened
        assert q.client_unread() is None and "could not be opened" in q.why_not
        assert q.board_unread() == 0
    finally:
        os.close(master), os.close(slave)
    c = checker()
    for i in range(2):
        c.observe(i, "rx", req("CG"), link=LinkSample(None, quiet_since=i - 0.001, why_not=q.why_not))
        c.observe(i + 0.001, "tx", ANSWER, link=LinkSample(board_unread=0))
    assert c.violations == []
    assert c.to_json()["not_checked"] == [f"reply-left-unread: not checked on this link: {q.why_not}"]


# --- a simulated pty: every interleaving, any reading speed -------------------------------------

class Pty:
    """The two queues of a pty, as the kernel keeps them, and the board on the master side."""

    def __init__(self):
        self.to_host = bytearray()   # the slave's input queue
        self.to_board = bytearray()  # the master's input queue
        self.model = DriveBoard(profile=PROFILE, now=0.0)
        self.checker = checker()
        self.quiet_since = 0.0
        self.answers = []            # length of each answer written
        self.seen = []               # (client stream offset read, client_unread) per board read
        self.rx = 0

    def look(self, now):
        if not self.to_board:
            self.quiet_since = now   # the server looks at least every 20 ms while idle

    def client_count(self):
        return len(self.to_host)     # at the request's arrival, as serial_server counts it

    def board_step(self, now):
        """What serial_server's loop does: read what waits, count, hand over, answer."""
        if not self.to_board:
            return
        data, self.to_board[:] = bytes(self.to_board), b""
        self.seen.append((self.rx, len(self.to_host)))
        self.rx += len(data)
        self.checker.observe(now, "rx", data, link=LinkSample(client_unread=self.client_count(),
                                                              quiet_since=self.quiet_since))
        self.quiet_since = now
        self.model.receive(data, now)
        out = self.model.poll(now)
        if out:
            self.checker.observe(now, "tx", out, link=LinkSample(board_unread=len(self.to_board),
                                                                 quiet_since=self.quiet_since))
            self.to_host += out
            self.answers.append(len(out))


class Host:
    """Sends each request in pieces, then reads its whole answer in pieces, as slowly as it
    likes. leave_lrc: it never reads an answer's last byte before sending on; it takes it in
    front of the next answer, at once after sending (hasty) or once that answer is there."""

    def __init__(self, requests, leave_lrc=False, hasty=False):
        self.requests = list(requests)
        self.leave = 1 if leave_lrc else 0
        self.hasty = hasty
        self.pending = b""
        self.to_read = 0        # bytes it means to take before its next request
        self.waiting_for = None  # the answer (its index) it reads next, None: none owed
        self.stale = 0
        self.sent = 0
        self.starts = []        # client stream offset of each request

    def step(self, pty, piece, chunk):
        if self.pending:
            pty.to_board += self.pending[:piece]
            self.pending = self.pending[piece:]
            return
        if self.waiting_for is not None:
            if len(pty.answers) > self.waiting_for and self.to_read is None:
                self.to_read = self.stale + pty.answers[self.waiting_for] - self.leave
            elif self.to_read is None:
                if self.hasty and self.stale:  # takes what it left before the answer is there
                    n = min(chunk, self.stale, len(pty.to_host))
                    del pty.to_host[:n]
                    self.stale -= n
                return
            n = min(chunk, self.to_read, len(pty.to_host))
            del pty.to_host[:n]
            self.to_read -= n
            if self.to_read == 0:
                self.waiting_for, self.stale = None, self.leave
            return
        if self.requests:
            raw = self.requests.pop(0)
            self.starts.append(self.sent)
            self.sent += len(raw)
            self.pending = raw
            if JUDGE.expected_answer(raw).answers:
                self.waiting_for, self.to_read = len(pty.answers), None

    @property
    def finished(self):
        return not self.requests and not self.pending and self.waiting_for is None


def simulate(schedule: bytes, host, steps=(0.0, 0.0001, 0.001, 0.01, 0.05), pty=None):
    """One interleaving: each byte of the schedule says how long passed and who moves (the
    board, or the host with how big a piece it writes and reads); 0, and every step after the
    schedule ran out, moves whoever has something to do."""
    pty = pty or Pty()
    now = 0.0
    for i in range(5000):
        if host.finished and not pty.to_board:
            break
        c = schedule[i] if i < len(schedule) else 0
        if not host.pending and not pty.to_board:  # a request goes out, and is read, whole
            now += steps[(c >> 1) % len(steps)]   # within the inter-byte timeout
        pty.look(now)
        board = bool(pty.to_board) if c & 1 == 0 else c & 16
        if board:
            pty.board_step(now)
        else:
            host.step(pty, 1 + (c >> 5) * 2, 1 + (c >> 3) * 3)
    assert host.finished, "the simulation ran out of steps"
    return pty


SCHEDULE = st.binary(max_size=400)
SIMULATED = settings(suppress_health_check=[HealthCheck.large_base_example, HealthCheck.too_slow])


def link_violations(pty):
    return [v for v in pty.checker.violations if v.rule in LINK_RULES]


REQUESTS = st.lists(gs.requests("drive", G).map(lambda ex: ex.raw), min_size=2, max_size=8)


@SIMULATED
@given(REQUESTS, SCHEDULE)
def test_a_correct_host_is_never_flagged_whatever_the_interleaving(requests, schedule):
    pty = simulate(schedule, Host(requests))
    assert link_violations(pty) == []


CG_TIMES = st.lists(st.just(req("CG")), min_size=2, max_size=6)
QUICK = (0.0, 0.0001, 0.001)  # the board never late: nothing is excused


@SIMULATED
@given(CG_TIMES, SCHEDULE)
def test_an_lrc_left_is_flagged_on_every_request_after_the_first(requests, schedule):
    """It reads only once the next answer is there: the byte always waits for the board."""
    host = Host(requests, leave_lrc=True)
    pty = simulate(schedule, host, QUICK)
    assert [v.rule for v in link_violations(pty)] == [Rule.REPLY_LEFT_UNREAD] * (len(requests) - 1)


@SIMULATED
@given(CG_TIMES, SCHEDULE)
def test_an_lrc_taken_right_after_sending_is_flagged_exactly_where_the_queue_showed_it(requests, schedule):
    """A hasty host may take the stale byte before the board has read its request: then the
    pty shows nothing, and nothing is reported; where the board read first, it is."""
    host = Host(requests, leave_lrc=True, hasty=True)
    pty = simulate(schedule, host, QUICK)
    shown = {start for start in host.starts[1:]
             if dict(pty.seen).get(start, 0) > 0}  # the board's read that began with it
    flagged = [v for v in link_violations(pty)]
    assert all(v.rule is Rule.REPLY_LEFT_UNREAD for v in flagged)
    assert len(flagged) == len(shown)




class CountedWhileQuiet(Pty):
    """A seeded fault, the old rule's idea: the count sampled every 5 ms while the line is
    quiet, instead of at the request's arrival."""

    def look(self, now):
        super().look(now)
        if not self.to_board and now - getattr(self, "sampled", -1.0) >= 0.005:
            self.quiet_count, self.sampled = len(self.to_host), now

    def client_count(self):
        return getattr(self, "quiet_count", 0)


def test_the_correct_host_property_can_fail():
    """On that fault, slow correct hosts are flagged: the property test above would see it."""
    import random
    flagged = 0
    for seed in range(100):
        schedule = bytes(random.Random(seed).randrange(256) for _ in range(300))
        pty = simulate(schedule, Host([req("CG")] * 4), pty=CountedWhileQuiet())
        flagged += bool(link_violations(pty))
    assert flagged > 10
