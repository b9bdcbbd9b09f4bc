"""`fuzz ... --workers N | --scheduler URL`: the campaign sharded over a Dask cluster
(fuzz/cluster.py), one target per shard; the merged findings written and printed."""
from __future__ import annotations

import json
from pathlib import Path

from .common import CliError


def run_on_cluster(*, parts, board, target, profile, revision, faults, allow_motion, allow_writes,
                   line_rate, seed, cases, duration, findings_dir, max_findings, json_path, meta,
                   workers, scheduler, dashboard, out, console):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    try:
        from distributed import KilledWorker
    except ImportError:
        raise CliError("--workers/--scheduler need Dask distributed: "
                       "pip install 'tetra-conformance[cluster]'") from None

    from tetra_conformance.conformance.cluster import ClusterError, cluster_client, dashboard_line
    from tetra_conformance.fuzz.campaign import write_finding
    from tetra_conformance.fuzz.targets import TargetError
    from tetra_conformance.fuzz.cluster import fuzz_on_cluster, plan

    if duration is not None:
        raise CliError("--duration does not shard (cases do): give --cases with --workers/--scheduler")
    targets = [t.strip() for t in target.split(",") if t.strip()]
    if len(targets) > 1 and any(t in ("reference", "model") for t in targets):
        raise CliError("--target: a list names devices, one per board (reference/model start one per worker)")
    make_parts = _Parts(parts, board, profile, revision, faults, allow_motion, allow_writes, line_rate)
    try:
        with cluster_client(workers or (len(targets) if not scheduler else None), scheduler, dashboard) as client:
            # an existing cluster: as many shards of our own board as it has workers
            shards = plan(cases, targets, workers or len(client.scheduler_info().get("workers", ())))
            if dashboard:
                console.print(dashboard_line(client), highlight=False)
            with Progress(TextColumn("fuzz {task.fields[where]}"), BarColumn(), MofNCompleteColumn(),
                          TextColumn("{task.fields[found]} finding(s)"), TimeRemainingColumn(),
                          console=console, transient=True) as bar:
                task = bar.add_task("fuzz", total=cases, found=0,
                                    where=f"{len(shards)} shard(s) on {scheduler or f'{workers} local worker(s)'}")
                s, where = fuzz_on_cluster(
                    client, shards, make_parts, seed, max_findings, meta,
                    lambda done, total, found: bar.update(task, completed=done, found=found))
    except ClusterError as exc:
        raise CliError(str(exc)) from None
    except TargetError as exc:  # a shard's board could not be opened or went away
        raise CliError(f"target: {exc}") from None
    except KilledWorker as exc:
        raise CliError(f"the cluster lost a worker running a shard: {exc}") from None
    for f in s.findings + s.unconfirmed:
        if findings_dir:
            f.path = str(write_finding(Path(findings_dir), f, meta | {"seed": seed,
                                                                        "target": where.get(id(f), target)}))
    out.print(f"{s.cases} cases over {len(shards)} shard(s) in {s.seconds:.1f} s "
              f"({s.cases / max(s.seconds, 1e-9):,.0f} exec/s), seed {seed}: {len(s.findings)} "
              f"finding(s)", highlight=False)
    for f in s.unconfirmed:
        out.print(f"  [yellow]not confirmed[/]: {f.rule}: {f.detail} (case {f.case}): {f.why}",
                  highlight=False)
    for f in s.findings:
        out.print(f"  [red]{f.rule}[/] x{f.count}: {f.detail} (case {f.case}, on {where.get(id(f))})",
                  highlight=False)
        out.print(f"    input ({len(f.input)} bytes, from {f.original_length}): "
                  f"{f.input.data.hex(' ')[:96]}" + (f"\n    file: {f.path}" if f.path else ""),
                  highlight=False)
    if json_path:
        Path(json_path).write_text(json.dumps({
            **meta, "seed": seed, "cases": s.cases, "seconds": round(s.seconds, 3),
            "shards": [{"target": sh.target, "first_case": sh.first_case, "cases": sh.cases} for sh in shards],
            "kinds": s.kinds, "bytes": {"sent": s.bytes_out, "received": s.bytes_in},
            "unconfirmed": [{"rule": f.rule, "detail": f.detail, "case": f.case, "why": f.why}
                            for f in s.unconfirmed],
            "judged_again": s.judged_again,
            "findings": [{"rule": f.rule, "detail": f.detail, "count": f.count, "case": f.case,
                          "target": where.get(id(f)), "input_hex": f.input.data.hex(" "),
                          "length": len(f.input), "original_length": f.original_length,
                          "file": f.path} for f in s.findings]}, indent=1))
    return 1 if s.findings else 0


class _Parts:
    """make_parts(target) for the shards: the CLI's own way of building a campaign's parts
    (picklable: `parts` is a module-level function, found by name on the worker)."""

    def __init__(self, parts, board, *rest):
        self.parts, self.board, self.rest = parts, board, rest

    def __call__(self, target):
        return self.parts(self.board, target, *self.rest)
