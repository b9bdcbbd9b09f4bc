"""pytest plugin: `pytest --tetra-board=drive [--tetra-target=...]` runs the conformance cases
as pytest items (one per case id). Without --tetra-board it adds nothing to a test run."""
from __future__ import annotations

import pytest


def pytest_addoption(parser):
    group = parser.getgroup("tetra-conformance")
    group.addoption("--tetra-board", choices=("power", "drive", "tcp"), default=None,
                    help="run the conformance cases for this board as pytest items")
    group.addoption("--tetra-target", default="reference",
                    help="target: reference, a serial device or pyserial URL, or HOST:PORT")
    group.addoption("--tetra-profile", default=None, help="device profile (TOML)")
    group.addoption("--tetra-no-motion", action="store_true", help="skip cases that move the robot")


class _Target:
    """One open target for the whole session, closed (and restored) at its end."""

    def __init__(self, config):
        from tetra_conformance.spec import load_profile
        self.board = config.getoption("--tetra-board")
        self.profile = load_profile(config.getoption("--tetra-profile"))
        self.revision = self.profile.revision_for(self.board)  # as the CLI picks it
        self.target = config.getoption("--tetra-target")
        self.no_motion = config.getoption("--tetra-no-motion")
        self._cm = None

    def open(self):
        if self._cm is None:
            from tetra_conformance.conformance.runner import open_target
            self._cm = open_target(self.board, self.target, self.profile, self.revision)
            self.ctx, self.server = self._cm.__enter__()
        return self

    def close(self):
        if self._cm is not None:
            self.ctx.stop_motion()
            self._cm.__exit__(None, None, None)


class CaseItem(pytest.Item):
    def __init__(self, *, case, target, **kw):
        super().__init__(**kw)
        self.case = case
        self.target = target

    def runtest(self):
        from tetra_conformance.conformance.runner import run_case
        t = self.target.open()
        r = run_case(t.ctx, self.case, t.server, t.revision, t.no_motion)
        if r.verdict == "skipped":
            pytest.skip(r.detail)
        if r.verdict in ("fail", "non-strict"):
            raise CaseFailure(r)

    def repr_failure(self, excinfo):
        if isinstance(excinfo.value, CaseFailure):
            r = excinfo.value.result
            frames = "\n".join(f"  -> {e.sent.hex(' ')}\n  <- {e.received.hex(' ') or '(nothing)'}"
                               for e in r.exchanges)
            return f"{r.case.id} [{r.case.level}, {r.case.section}] {r.verdict}: {r.detail}\n{frames}"
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return "tetra-conformance", None, f"{self.case.id}: {self.case.title}"


class CaseFailure(Exception):
    def __init__(self, result):
        super().__init__(result.detail)
        self.result = result


class CaseCollector(pytest.Collector):
    def collect(self):
        from tetra_conformance.conformance.runner import cases_for
        t = self.config._tetra_target
        for case in cases_for(t.board, t.profile, t.revision):
            yield CaseItem.from_parent(self, name=case.id, case=case, target=t)


def pytest_configure(config):
    if config.getoption("--tetra-board", None):
        config._tetra_target = _Target(config)


def pytest_collection(session):
    """With --tetra-board the run is the board's cases, and only them: collect those instead of
    the test files under the current folder (so pytest's "collected N items" is the cases)."""
    if not session.config.getoption("--tetra-board", None):
        return None
    from _pytest.runner import collect_one_node
    collector = CaseCollector.from_parent(session, name=f"tetra-{session.config._tetra_target.board}")
    report = collect_one_node(collector)
    session.ihook.pytest_collectreport(report=report)
    items = list(report.result)
    session.config.hook.pytest_collection_modifyitems(session=session, config=session.config, items=items)
    session.items = items
    session.testscollected = len(items)
    session.config.hook.pytest_collection_finish(session=session)
    return True


def pytest_unconfigure(config):
    t = getattr(config, "_tetra_target", None)
    if t is not None:
        t.close()
