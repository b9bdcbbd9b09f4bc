"""How a campaign gets its target, a fresh one in its start state for shrinking, and, once it
went away, how it went (`diagnose`, transport.supervisor) and whether it can be started again
(`restartable`, `restart`).

`model` is our board model in-process (simulated time; the fastest); `reference` our board on a
pty or our TCP module on a local port, started here (as `check` does; a TCP fault that ends the
module's process serves it as a program of its own); a program started with --target-cmd; and
anything else a real device: a serial device or pyserial URL, or HOST:PORT for the TCP module.
A device (and a program that is still alive) is not restarted for a fresh target: the same one,
its port reopened; one that died is restarted (--target-cmd, --restart-cmd) or ends the campaign.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from tetra_conformance.conformance.reference_impl.command import reference_command
from tetra_conformance.conformance.reference_impl.faults import ending_the_process
from tetra_conformance.conformance.reference_impl.serial_server import make_board
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.transport import AddressError, parse_target
from tetra_conformance.transport.stall import monitor
from tetra_conformance.transport.supervisor import Lifecycle, Probe, StartError

from .targets import ModelTarget, SerialTarget, TargetError, TcpTarget


def _target_at(board, address):
    if address.kind == "tcp":
        return TcpTarget(address.host, address.port)
    return SerialTarget(address.url)


class _Watched:
    """What every opener of a real target shares: a supervisor that says how it went away."""
    restartable = True
    supervisor = None

    def diagnose(self, target):
        """None: it answers; else the transport.supervisor.Death of how it went away."""
        sup = self.supervisor_for(target)
        return sup.diagnose(target.stream) if sup is not None else None

    def supervisor_for(self, target):
        return self.supervisor

    def ready(self, target):
        """The campaign's target, alive: shrinking may have killed it (a restart, where it can)."""
        return target

    def restart(self, target):
        """A target that died, started again: -> the target to go on with."""
        try:
            self.close(target)
        except OSError:
            pass
        return self.open()


class ModelOpener(_Watched):
    kind = "model"

    def __init__(self, board, profile, revision, faults):
        self._make = lambda now: make_board(board, profile=profile, faults=faults, revision=revision,
                                            now=now)

    def open(self):
        return ModelTarget(self._make)

    fresh = open

    def release(self, target):
        pass

    close = release


class ReferenceSerialOpener(_Watched):
    """Our board served by `tetra-conform serve BOARD --pty` in a process of its own: sharing
    the campaign's process (and its GIL) made the board answer late now and then, a false
    finding. A fresh board for shrinking is a `restart` event on its stdin (parameters saved
    with PF survive, as on a real board) and a reopened port."""
    kind = "reference"

    def __init__(self, board, profile, revision, faults, line_rate=False):
        self.board, self.revision, self.profile = board, revision, profile
        self.args = [board, "--pty", "--revision", revision]
        if profile.source and Path(profile.source).is_file():
            self.args += ["--profile", str(profile.source)]
        for f in faults:
            self.args += ["--fault", f]
        if line_rate:
            self.args.append("--line-rate")
        self.proc = None
        self.target = None

    def open(self):
        self._dir = tempfile.TemporaryDirectory(prefix="tetra-fuzz-")
        # --until-stdin-closes: the board ends when this process does, however it ends (its
        # stdin is our pipe); on SIGTERM this process closes it first (cli.Terminated)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tetra_conformance", "serve", *self.args, "--state", self._dir.name,
             "--until-stdin-closes"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            path = self.proc.stdout.readline().strip()
            if not path:
                err = self.proc.stderr.read()
                raise TargetError(f"the reference board did not start: {err.strip()[-300:]}")
            self.target = SerialTarget(path)
        except BaseException:  # (SIGTERM while it starts, too)
            self._stop_board()
            raise
        self.supervisor = Lifecycle().supervisor(self.board, Probe.for_board(self.board, self.revision,
                                                                             self.profile), target=path)
        return self.target

    def fresh(self):
        if self.proc is None:
            return self.open()
        self.proc.stdin.write("restart\n")
        self.proc.stdin.flush()
        while True:  # the server says so on stderr once it has restarted
            line = self.proc.stderr.readline()
            if not line or line.startswith("event:"):
                break
        self.target.recover()
        return self.target

    def release(self, target):
        pass

    def close(self, target):
        try:
            target.close()
        finally:  # (a second SIGTERM while closing must not leave the board behind)
            self._stop_board()

    def _stop_board(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._dir.cleanup()


class SupervisedOpener(_Watched):
    """One target watched by a supervisor (transport.supervisor): a device someone else serves
    (restarted by --restart-cmd, if given), or a program the harness starts (--target-cmd; our
    TCP module with a fault that ends its process). One target object throughout: a restart
    points it at the new address, so the campaign's target and shrinking's stay the same."""

    def __init__(self, board, supervisor, kind="device", state_dir=None):
        self.board, self.supervisor, self.kind = board, supervisor, kind
        self.state_dir = state_dir   # our module's state folder, removed at the end
        self.target = None
        self.dead = False     # it went away and has not been restarted yet

    @property
    def restartable(self):
        return self.supervisor.restartable

    def open(self):
        try:
            address = self.supervisor.start()
            self.target = _target_at(self.board, address)
        except (StartError, AddressError) as exc:
            self.supervisor.close()
            raise TargetError(str(exc)) from None
        self.dead = False
        return self.target

    def diagnose(self, target):
        death = self.supervisor.diagnose(target.stream)
        if death is not None and not death.recovered:
            self.dead = True
        return death

    def restart(self, target):
        try:
            address = self.supervisor.restart()
            target.reattach(address)
        except StartError as exc:
            raise TargetError(f"it could not be restarted: {exc}") from None
        self.dead = False
        return target

    def ready(self, target):
        if (self.dead or self.supervisor.exited()) and self.restartable:
            return self.restart(target)
        return target

    def fresh(self):
        """A target in its start state: the program started again where it died; else the
        same one, its port reopened (a live target is not restarted for every shrinking try)."""
        if self.target is None:
            return self.open()
        if (self.dead or self.supervisor.exited()) and self.restartable:
            return self.restart(self.target)
        self.target.recover()
        return self.target

    def release(self, target):
        pass

    def close(self, target):
        try:
            target.close()
        finally:
            self.supervisor.close()
            if self.state_dir:
                shutil.rmtree(self.state_dir, ignore_errors=True)


def DeviceSerialOpener(url, board="drive", profile=None, revision=None, lifecycle=None):
    return SupervisedOpener(board, (lifecycle or Lifecycle()).supervisor(
        board, Probe.for_board(board, revision, profile), target=url))


def DeviceTcpOpener(host, port, profile=None, revision=None, lifecycle=None):
    return SupervisedOpener("tcp", (lifecycle or Lifecycle()).supervisor(
        "tcp", Probe.for_board("tcp", revision, profile), target=f"{host}:{port}"))


class ReferenceTcpOpener(_Watched):
    kind = "reference"

    def __init__(self, profile, revision, faults):
        self.kw = dict(revision=revision, faults=faults, quiet=True)
        self._probe = Probe.for_board("tcp", revision, profile)
        self._stops = {}
        self._dirs = []

    def open(self):
        d = tempfile.TemporaryDirectory(prefix="tetra-fuzz-")
        self._dirs.append(d)
        server, (host, port), stop = start_tcp_thread(state_dir=d.name, **self.kw)
        t = TcpTarget(host, port, server)
        self._stops[id(t)] = stop
        # our module shares this process: the time its thread waits for a CPU is the host's
        monitor().watch_thread(server.thread.native_id)
        return t

    def supervisor_for(self, target):
        return Lifecycle().supervisor("tcp", self._probe, target=f"{target.addr[0]}:{target.addr[1]}")

    fresh = open

    def release(self, target):
        target.close()
        monitor().forget_thread(target.reference.thread.native_id)
        self._stops.pop(id(target), lambda: None)()

    def close(self, target):
        self.release(target)
        for d in self._dirs:
            d.cleanup()


def opener_for(board, target, profile, revision, faults=(), line_rate=False, lifecycle=None):
    life = lifecycle or Lifecycle()
    is_ours = target in ("reference", "model") and life.target_cmd is None
    if faults and not is_ours:
        raise TargetError("--fault applies to the reference and model targets only")
    probe = Probe.for_board(board, revision, profile)
    if life.target_cmd is not None:
        return SupervisedOpener(board, life.supervisor(board, probe), kind="started")
    if board == "tcp":
        if target == "model":
            raise TargetError("the TCP module has no in-process model target (its faults live in "
                              "the server): use reference")
        if target == "reference":
            if ending_the_process(faults):   # a real crash: the module as a program of its own
                state = tempfile.mkdtemp(prefix="tetra-fuzz-")
                return SupervisedOpener("tcp", life.supervisor(
                    "tcp", probe, target_cmd=reference_command("tcp", profile, revision, faults, state)),
                    kind="reference", state_dir=state)
            return ReferenceTcpOpener(profile, revision, faults)
        try:
            addr = parse_target(target, board)
        except AddressError as exc:
            raise TargetError(str(exc)) from None
        return DeviceTcpOpener(addr.host, addr.port, profile, revision, life)
    if target == "model":
        return ModelOpener(board, profile, revision, faults)
    if target == "reference":
        return ReferenceSerialOpener(board, profile, revision, faults, line_rate)
    return DeviceSerialOpener(target, board, profile, revision, life)
