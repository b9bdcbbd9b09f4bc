"""Hypothesis state machines over the sans-I/O models: random sequences of valid commands,
mutations and the passing of time, with the fuzz oracle judging every answer and invariants
checked after every step (what was set reads back). Run by the tests; usable on their own:

    from tetra_conformance.fuzz.machines import DriveMachine
    DriveMachine.TestCase().runTest()
"""
from __future__ import annotations

import random

from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule

from tetra_conformance.conformance.reference_impl.serial_server import make_board
from tetra_conformance.conformance.reference_impl.tcp_robot import TcpRobot
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.spec.strategies import field_values
from tetra_conformance.spec.tcp_module import tcp_grammar
from tetra_conformance.spec.tcp_stream import split_messages

from .generate import SerialGenerator, TcpGenerator
from .inputs import FuzzInput
from .oracle import SerialOracle, TcpOracle
from .targets import ModelTarget, TcpTarget

PROFILE = default_profile()


class _BoardMachine(RuleBasedStateMachine):
    board = ""
    faults = ()  # a subclass with faults shows the machine catching them

    def __init__(self):
        super().__init__()
        self.g = serial_grammar(PROFILE.revision, PROFILE)
        self.target = ModelTarget(lambda now: make_board(self.board, profile=PROFILE, now=now,
                                                         faults=self.faults))
        self.oracle = SerialOracle(self.g, self.board, PROFILE)
        self.gen = SerialGenerator(self.g, self.board, PROFILE)
        self.shadow = {}   # (reader code, its request values) -> (ReadBack, value we set)

    def _send(self, inp):
        full, exps = self.oracle.with_probe(inp)
        pieces = self.target.exchange(full.chunks, self.oracle.listen)
        problems = self.oracle.judge(exps, pieces, self.target.write_times[-1])
        assert not problems, (inp.to_json(), problems)
        return b"".join(d for _, d in pieces)

    @rule(data=st.data())
    def valid_command(self, data):
        cmd = data.draw(st.sampled_from(self.gen.cmds), label="command")
        values = data.draw(field_values(self.g, cmd, cmd.request.fields), label="values")
        raw = self.g.encode_request(cmd.code, list(values.values()), self.board)
        answer = self._send(FuzzInput("valid", ((raw, 0.0),), cmd.code))
        if answer and self.oracle.judge_.is_success(cmd.code, self.g.decode(answer, self.board, cmd.code)):
            self._remember(cmd.code, values)  # carried out (spec.exchange says so)

    @rule(seed=st.integers(0, 2**32 - 1))
    def mutated_input(self, seed):
        inp = self.gen.case(random.Random(seed))
        self._send(inp)
        # a mutation can still carry valid setters (a duplicate, a flip that lands on a value):
        # what they set is not tracked, so forget what they may have changed
        self._forget({e.code for e in self.oracle.expectations(inp) if e.what == "ok"})

    @rule(seconds=st.sampled_from([0.001, 0.05, 0.3, 2.5]))
    def time_passes(self, seconds):
        self.target.wait(seconds)

    def _remember(self, code, values):
        """What a setter set, where its declaration says it reads back."""
        rb = self.g.lookup(code, self.board).read_back
        if rb is None:
            return
        key = (rb.reader, rb.request_values(values))
        before = None
        if rb.bit is not None:
            before = self.shadow[key][1] if key in self.shadow else rb.shown(self._read(*key).fields)
        self.shadow[key] = (rb, rb.expected(values, before))

    def _forget(self, codes):
        readers = {rb.reader for rb in (self.g.lookup(c, self.board).read_back for c in codes) if rb}
        for key in [k for k in self.shadow if k[0] in readers]:
            del self.shadow[key]

    def _read(self, code, values=()):
        raw = self.g.encode_request(code, list(values), self.board)
        answer = self._send(FuzzInput("probe", ((raw, 0.0),), code))
        return self.g.decode(answer, self.board, code)

    @invariant()
    def what_was_set_reads_back(self):
        for (reader, values), (rb, want) in self.shadow.items():
            got = rb.shown(self._read(reader, values).fields)
            assert got == want, f"{reader}{list(values)} shows {got}, {want} was set"


class PowerMachine(_BoardMachine):
    board = "power"


class DriveMachine(_BoardMachine):
    board = "drive"


class TcpMachine(RuleBasedStateMachine):
    """Over the TCP robot model: every answer as the grammar says; maps saved are listed."""
    faults = ()

    def __init__(self):
        super().__init__()
        import tempfile

        self._dir = tempfile.TemporaryDirectory(prefix="tetra-machine-")
        self.g = tcp_grammar("2024-01-25")
        self.robot = TcpRobot("2024-01-25", self._dir.name, faults=self.faults)
        self.oracle = TcpOracle(self.g, PROFILE)
        self.gen = TcpGenerator(self.g, PROFILE)
        self.now = 0.0
        self.maps = set()

    def _send(self, inp):
        exps = self.oracle.expectations(inp)
        out = b""
        for msg in split_messages(inp.data):  # the server's framing (spec.tcp_stream)
            out += self.robot.handle(msg, self.now) or b""
        problems = self.oracle.judge(exps, [(0.0, out)] if out else [], 0.0)
        assert not problems, (inp.to_json(), problems)
        return out

    @rule(seed=st.integers(0, 2**32 - 1))
    def any_input(self, seed):
        self._send(self.gen.case(random.Random(seed)))

    @rule(name=st.text("abcdefghij_-0123456789", min_size=1, max_size=12))
    def save_a_map(self, name):
        self._send(FuzzInput("valid", ((self.g.encode_request("MSV", [name]), 0.0),), "MSV"))
        self.maps.add(name)

    @rule(seconds=st.sampled_from([0.01, 0.5, 5.0]))
    def time_passes(self, seconds):
        self.now += seconds
        self.robot.advance(self.now)

    @invariant()
    def saved_maps_are_listed(self):
        answer = self._send(FuzzInput("valid", ((self.g.encode_request("MAPLIST"), 0.0),), "MAPLIST"))
        listed = set(self.g.decode(answer).values)
        assert self.maps <= listed, (self.maps - listed)

    def teardown(self):
        self._dir.cleanup()


class TcpServerMachine(TcpMachine):
    """The same rules through a real socket to the asyncio server on 127.0.0.1, so its framing
    (reads that split or batch requests) is in the loop too."""

    def __init__(self):
        super().__init__()
        self.server, (host, port), self._stop = start_tcp_thread(
            revision="2024-01-25", state_dir=self._dir.name, quiet=True, faults=self.faults)
        self.target = TcpTarget(host, port)

    def _send(self, inp):
        # a probe after anything that may answer nothing: silence is then seen, not waited out
        full, exps = self.oracle.with_probe(inp)
        pieces = self.target.exchange(full.chunks, self.oracle.listen, self.oracle.done(exps))
        problems = self.oracle.judge(exps, pieces, self.target.write_times[-1], closed=self.target.closed)
        assert not problems, (inp.to_json(), problems)
        return b"".join(d for _, d in pieces)  # (with the probe's answer, when one was added)

    @rule(seconds=st.sampled_from([0.01, 0.5, 5.0]))
    def time_passes(self, seconds):
        pass  # the server's robot runs on real time; a campaign is not the place to wait

    def teardown(self):
        self.target.close()
        self._stop()
        super().teardown()
