"""A fuzz campaign sharded over a Dask cluster: shard k sends the inputs a single campaign of
the same seed sends for its cases [first_k, first_k + count_k), against a target of its own
(our reference board started on the worker, or one device of the rack). Findings are merged:
one per cause (rule and key, as one campaign dedups them), the earliest case kept, counts
summed. Each finding names its seed and (global) case, and replays from them alone: the
generator is deterministic in its random stream, so case c of seed s is the same input
whichever shard sent it (`input_at`).

The workers run fuzz.campaign.Campaign unchanged; only its generator is wrapped, to start at
the shard's first case, and its progress is sent to the client as a Dask event.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field

from .campaign import Summary

PROGRESS_TOPIC = "tetra-fuzz-progress"
OURS = ("reference", "model")   # targets each task starts its own of (a device is one board)


@dataclass(frozen=True)
class Shard:
    index: int
    target: str
    first_case: int
    cases: int


def plan(cases: int, targets: list[str], workers: int | None) -> list[Shard]:
    """One shard per target (devices: one per board in the rack), or `workers` shards of the
    same target (`reference`, `model`: each shard starts its own). Case ranges split evenly."""
    ours = len(targets) == 1 and targets[0] in OURS  # one started per shard
    shards = max(1, workers or 1) if ours else len(targets)
    shards = min(shards, cases)
    per, extra = divmod(cases, shards)
    out, first = [], 0
    for k in range(shards):
        n = per + (k < extra)
        out.append(Shard(k, targets[k % len(targets)], first, n))
        first += n
    return out


class FromCase:
    """A generator that starts at case `first`: the draws of the cases before it are made and
    dropped, so the random stream is where a single campaign's is at that case. The last
    `keep` inputs dropped are kept (`kept`): a resumed campaign's inputs before its first."""

    def __init__(self, gen, first: int, keep: int = 0):
        self.gen = gen
        self.skip = first
        self.keep = keep
        self.kept = []

    def fast_forward(self, rnd):
        while self.skip:
            inp = self.gen.case(rnd)
            self.skip -= 1
            if self.skip < self.keep:
                self.kept.append(inp)
        return self.kept

    def case(self, rnd):
        self.fast_forward(rnd)
        return self.gen.case(rnd)

    def __getattr__(self, name):
        return getattr(self.gen, name)


def input_at(gen, seed: int, case: int):
    """The input case `case` of a campaign with `seed` sends (what a finding replays from)."""
    return FromCase(gen, case).case(random.Random(seed))


@dataclass
class ShardResult:
    shard: Shard
    summary: Summary
    meta: dict = field(default_factory=dict)


def run_shard(shard: Shard, make_parts, seed: int, max_findings: int, meta: dict) -> ShardResult:
    """On a worker: `make_parts(target)` -> (opener, oracle, generator, end checks)."""
    from .campaign import Campaign

    opener, oracle, gen, ends = make_parts(shard.target)
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        worker = None

    def progress(s, elapsed):
        if worker is not None:
            worker.log_event(PROGRESS_TOPIC, {"shard": shard.index, "cases": s.cases,
                                              "findings": len(s.findings), "of": shard.cases})

    campaign = Campaign(board=meta.get("board"), opener=opener, oracle=oracle,
                        generator=FromCase(gen, shard.first_case), seed=seed, cases=shard.cases,
                        findings_dir=None, max_findings=max_findings,
                        meta=meta | {"target": shard.target}, progress=progress, end_checks=ends,
                        defer_shrink=shard.target in OURS)
    s = campaign.run()
    for f in s.findings + s.unconfirmed:
        f.case += shard.first_case  # the campaign counts from 0: the case of the whole run
    for j in s.judged_again:
        j["case"] += shard.first_case
    return ShardResult(shard, s, meta | {"target": shard.target})


def settle_task(make_parts, target: str, finding, meta: dict):
    """On a worker, with a board of its own: shrink and confirm one deferred finding."""
    from .campaign import Campaign

    opener, oracle, gen, ends = make_parts(target)
    c = Campaign(board=meta.get("board"), opener=opener, oracle=oracle, generator=gen, meta=meta)
    try:
        return finding, c.settle(finding)
    finally:
        board = getattr(opener, "target", None)  # the board shrinking started, if it did
        if board is not None:
            opener.close(board)


def merge(results: list[ShardResult]) -> tuple[Summary, dict]:
    """-> (one Summary, {id(finding): target it was found on}); one finding per cause."""
    total = Summary()
    where, seen = {}, {}
    for r in sorted(results, key=lambda r: r.shard.first_case):
        s = r.summary
        total.cases += s.cases
        total.seconds = max(total.seconds, s.seconds)  # the shards ran side by side
        total.bytes_out += s.bytes_out
        total.bytes_in += s.bytes_in
        total.paused += s.paused
        total.end_checks += s.end_checks
        for k, v in s.kinds.items():
            total.kinds[k] = total.kinds.get(k, 0) + v
        total.unconfirmed += s.unconfirmed
        total.judged_again += s.judged_again
        for f in s.findings:  # shards in case order: the first seen is the earliest
            old = seen.get(f.signature)
            if old is None:
                seen[f.signature] = f
                total.findings.append(f)
                where[id(f)] = r.shard.target
            else:
                old.count += f.count
    total.findings.sort(key=lambda f: f.case)
    return total, where


def fuzz_on_cluster(client, shards, make_parts, seed, max_findings, meta, progress=None):
    """Run the shards as tasks; `progress(done_cases, total_cases, findings)` as events arrive.
    -> (merged Summary, {id(finding): target})."""
    from distributed import as_completed

    done = {}
    total = sum(s.cases for s in shards)

    def on_event(event):
        _, msg = event
        done[msg["shard"]] = (msg["cases"], msg["findings"])
        if progress:
            progress(sum(c for c, _ in done.values()), total, sum(f for _, f in done.values()))

    if progress:
        client.subscribe_topic(PROGRESS_TOPIC, on_event)
    try:
        futures = [client.submit(run_shard, s, make_parts, seed, max_findings, meta, pure=False,
                                 key=f"fuzz-shard-{s.index}-s{seed}-c{s.first_case}") for s in shards]
        results = []
        for fut in as_completed(futures):
            r = fut.result()
            results.append(r)
            done[r.shard.index] = (r.summary.cases, len(r.summary.findings))
            if progress:
                progress(sum(c for c, _ in done.values()), total, sum(f for _, f in done.values()))
    finally:
        if progress:
            client.unsubscribe_topic(PROGRESS_TOPIC)
    total, where = merge(results)
    # one task per cause, side by side: each shard found its causes and left them unshrunk
    deferred = [f for f in total.findings if f.deferred]
    if deferred:
        futures = [client.submit(settle_task, make_parts, where[id(f)], f, meta | {"target": where[id(f)]},
                                 pure=False, key=f"fuzz-settle-{i}-s{seed}-c{f.case}")
                   for i, f in enumerate(deferred)]
        settled = {}
        for fut in as_completed(futures):
            f, confirmed = fut.result()
            settled[(f.rule, f.key)] = (f, confirmed)
        kept = []
        for f in total.findings:
            if not f.deferred:
                kept.append(f)
                continue
            g, confirmed = settled[f.signature]
            g.count = f.count
            where[id(g)] = where.pop(id(f))
            (kept if confirmed else total.unconfirmed).append(g)
        total.findings = kept
    return total, where
