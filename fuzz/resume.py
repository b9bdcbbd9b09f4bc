"""What a fuzz campaign needs to go on after it was killed, as JSON a results database keeps:
where it was (the next case, the counts so far, how many inputs before it a finding may need),
and its findings. `ResumePoint.restore` puts a new campaign where the old one was: the
generator fast-forwarded over the finished cases (cluster.FromCase, as a shard starts), the
summary and findings as recorded.

The target starts again too. Our in-process `model` is rebuilt exactly: `rebuild_model` sends
it the finished cases again (the campaign's own loop, without shrinking or recording), so every
answer after the resume is the one the uninterrupted campaign got. A `reference` board is
started fresh and a device is taken as it is (as a shard takes its board)."""
from __future__ import annotations

from .campaign import Campaign, Finding
from .cluster import FromCase
from .inputs import FuzzInput

UNLIMITED = 10 ** 9


def finding_to_json(f: Finding) -> dict:
    return {"rule": str(f.rule), "key": f.key, "detail": f.detail, "case": f.case,
            "input": f.input.to_json(), "original_length": f.original_length,
            "expected": f.expected, "got": [list(g) for g in f.got],
            "written": f.written.to_json() if f.written is not None else None,
            "reproduced_alone": f.reproduced_alone, "shrink_tries": f.shrink_tries,
            "count": f.count, "path": f.path, "before": f.before}


def finding_from_json(d: dict) -> Finding:
    f = Finding(d["rule"], d["detail"], int(d["case"]), FuzzInput.from_json(d["input"]),
                int(d["original_length"]), list(d.get("expected") or []),
                [tuple(g) for g in d.get("got") or []], key=d.get("key") or "")
    f.written = FuzzInput.from_json(d["written"]) if d.get("written") else None
    f.reproduced_alone = bool(d.get("reproduced_alone", True))
    f.shrink_tries = int(d.get("shrink_tries") or 0)
    f.count = int(d.get("count") or 1)
    f.path = d.get("path")
    f.before = list(d.get("before") or [])
    return f


def checkpoint(s, next_case: int, recent: list, prev_failed: bool, target) -> dict:
    """The campaign between two cases, as told by Campaign.on_case."""
    return {"next_case": next_case, "recent": len(recent), "prev_failed": prev_failed,
            "kinds": dict(s.kinds), "paused": s.paused, "restarts": s.restarts,
            "causes": [[rule, key, n, text] for (rule, key), (n, text) in s.causes.items()],
            "bytes": [target.bytes_out, target.bytes_in]}


class ResumePoint:
    def __init__(self, state: dict, findings: list, unconfirmed: list, elapsed: float,
                 rebuilt: bool):
        self.state = state
        self.first_case = int(state["next_case"])
        self.findings = findings          # Finding objects, in the order they were found
        self.unconfirmed = unconfirmed
        self.elapsed = elapsed            # seconds the campaign had run
        self.rebuilt = rebuilt            # the target was brought to where it was (the model)

    def restore(self, campaign, rnd, s, seen, recent, target):
        """-> (next case, prev, prev_failed); fills the summary, findings and recent inputs."""
        st = self.state
        ff = FromCase(campaign.gen, self.first_case, keep=int(st.get("recent") or 0))
        recent.extend(ff.fast_forward(rnd))
        s.kinds.update(st.get("kinds") or {})
        s.paused = float(st.get("paused") or 0.0)
        s.restarts = int(st.get("restarts") or 0)
        for rule, key, n, text in st.get("causes") or []:
            s.causes[(rule, key)] = [int(n), text]
        s.cases = self.first_case
        s.findings.extend(self.findings)
        s.unconfirmed.extend(self.unconfirmed)
        for f in self.findings:
            seen[f.signature] = f
        if not self.rebuilt:   # a fresh target: its byte counts go on from the old one's
            out, inn = st.get("bytes") or (0, 0)
            target.bytes_out += int(out)
            target.bytes_in += int(inn)
        prev = (self.first_case - 1, ff.kept[-1]) if ff.kept else None
        return self.first_case, prev, bool(st.get("prev_failed"))


class _KeepLast:
    """An opener whose campaign leaves its last target open, for the next campaign to take."""

    def __init__(self, opener):
        self.opener = opener
        self.kind = opener.kind
        self.last = None

    def open(self):
        return self.opener.open()

    def fresh(self):
        return self.opener.fresh()

    def release(self, target):
        self.opener.release(target)

    def close(self, target):
        self.last = target

    def __getattr__(self, name):
        # the rest of the opener's interface (diagnose, ready, restart, ...) is the opener's own
        return getattr(self.opener, name)


class HandOver(_KeepLast):
    """The opener of a resumed campaign: its first target is the one rebuilt for it."""

    def __init__(self, opener, target):
        super().__init__(opener)
        self.target = target

    def open(self):
        t, self.target = self.target, None
        return t if t is not None else self.opener.open()

    def close(self, target):
        self.opener.close(target)


def rebuild_model(board, opener, oracle, generator, seed, first_case, progress=None):
    """A model target in the state the campaign left it at `first_case`: the campaign's loop
    over the finished cases again, finding nothing to shrink, recording nothing."""
    keep = _KeepLast(opener)
    Campaign(board=board, opener=keep, oracle=oracle, generator=generator, seed=seed,
             cases=first_case, max_findings=UNLIMITED, defer_shrink=True, progress=progress).run()
    return keep.last
