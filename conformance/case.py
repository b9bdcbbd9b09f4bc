"""A conformance case: a stable id, a title, the PROTOCOL.md section it checks, a level, and a
check that runs against a Context and says what went wrong."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from tetra_conformance.spec import revisions

PASS, FAIL, NONSTRICT, SKIPPED = "pass", "fail", "non-strict", "skipped"


class CaseFailed(AssertionError):
    """`rule`: the id of what broke (`late-answer`, `wrong-answer`, ...; None for a case's own
    check). Context.judge adds the exchange, command and step (setup/test/restore) it came from."""

    def __init__(self, detail="", rule=None, cause=None):
        super().__init__(detail)
        self.rule = rule
        self.cause = cause   # the defect this failure shows, where the check knows (causes.py)
        self.exchange = None
        self.command = None
        self.step = None
        self.expected = None
        self.in_doubt = 0.0   # a stall of the host (s) that could explain this failure: judge again


class CaseSkipped(Exception):
    pass


def case_id(base: str, revisions_) -> str:
    """A case of a command declared for some revisions only says so: `TCP-LDL-001@2024-01-25`
    (the first revision it belongs to). Cases of every revision keep their plain id."""
    given = tuple(revisions_)
    if set(given) >= set(revisions.NAMES):
        return base
    return f"{base}@{given[0]}"


def check(condition, detail: str, rule: str | None = None, cause: str | None = None):
    if not condition:
        raise CaseFailed(detail, rule, cause)


@dataclass
class Case:
    id: str                  # e.g. DRV-BE-004; stable across runs
    title: str
    section: str             # PROTOCOL.md section
    level: str               # MUST | SHOULD
    board: str
    run: Callable            # run(ctx) -> detail string on success; raises CaseFailed
    motion: bool = False
    revisions: tuple | None = None  # None: every revision there is (spec/revisions.py), read now
    needs_reference: str = ""  # non-empty: only the reference target can do this (the reason)
    command: str | None = None
    setting: str | None = None  # the profile setting (spec/settings.py) its verdict depends on
    # the defect a failure of this case shows, in a few words: failures of one defect are one
    # cause in the reports however many cases show it (conformance/causes.py)
    cause: str = ""

    def __post_init__(self):
        if self.revisions is None:
            self.revisions = tuple(revisions.NAMES)


@dataclass
class Result:
    case: Case
    verdict: str
    detail: str
    exchanges: list = field(default_factory=list)
    seconds: float = 0.0
    # where a failure came from: {rule, step, command, frame (index in exchanges) or None}
    failure: dict | None = None
    babbling: bool = False    # the target sent without being asked: the run stops asking
    death: object = None      # transport.supervisor.Death: the target went away during it
    judged_again: list = field(default_factory=list)  # ms the host stalled, per try in doubt
    not_judged: bool = False  # skipped: a stall of the host could explain every try's failure

    def to_json(self):
        c = self.case
        return {"id": c.id, "title": c.title, "section": c.section, "level": c.level,
                "board": c.board, "command": c.command, "motion": c.motion,
                "revisions": list(c.revisions), "verdict": self.verdict, "detail": self.detail,
                "failure": self.failure,
                **({"death": self.death.site} if self.death is not None else {}),
                **({"setting": c.setting} if c.setting else {}),
                **({"judged_again_host_stall_ms": self.judged_again} if self.judged_again else {}),
                "seconds": round(self.seconds, 4), "frames": [e.to_json() for e in self.exchanges]}
