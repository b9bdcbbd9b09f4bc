"""--db, --no-db, --web and --resume: how check, fuzz, replay and clientcheck record their runs
in the results database (conformance/resultsdb/). The database is a listener: each command
hands it what its own hooks already give (run_cases' progress, the campaign's on_case), and
`recorded` notes how the command ended (done with its exit code, an error, interrupted).

--resume ID repeats the options the run was recorded with; only outputs (--json, --html, ...)
may be given again."""
from __future__ import annotations

import functools
import os

import click

from .common import CliError

WEB_DEFAULT = "127.0.0.1:8642"


def _web_value(value):
    """HOST:PORT, or a PORT alone (on 127.0.0.1); port 0 takes any free one."""
    host, sep, port = str(value).rpartition(":")
    if not sep:
        host, port = "127.0.0.1", value
    host = host.strip("[]")
    if not host or not port.isdigit() or int(port) > 65535:
        raise CliError(f"--web {value}: expected HOST:PORT (e.g. {WEB_DEFAULT})")
    return host, int(port)


def recorded(kind, resumable=(), outputs=(), web=False, not_recorded=None):
    """Adds --db/--no-db (and --web, --resume) to a command; its callback gets `rec`.
    not_recorded: (parameter name, option) that makes a run of the command one that is not
    recorded (fuzz --replay: one finding reproduced, no campaign): the database is then not
    opened, so not created either, as with --no-db; --db, --web or --resume with it is an error."""
    def deco(f):
        if resumable:
            f = click.option("--resume", "resume_id", type=click.IntRange(1), metavar="ID",
                             help="Go on with an interrupted run of the results database, with its "
                                  "recorded options (only outputs may be given again).")(f)
        if web:
            f = click.option("--web", "web_addr", is_flag=False, flag_value=WEB_DEFAULT, default=None,
                             metavar="[HOST:PORT]",
                             help=f"Serve a live page of this run (default {WEB_DEFAULT}; loopback "
                                  f"unless a host is given).")(f)
        f = click.option("--no-db", is_flag=True, help="Record nothing in the results database.")(f)
        f = click.option("--db", "db_path", type=click.Path(dir_okay=False), default=None,
                         help="Results database (default: $TETRA_DB, else ./tetra-results.sqlite).")(f)

        @functools.wraps(f)
        def wrapper(**kw):
            if not_recorded and kw.get(not_recorded[0]):
                _not_recorded(kw, *not_recorded)
            rec = Recording.from_options(kind, kw, resumable, outputs)
            try:
                kw["rec"] = rec
                if "board" in kw and kw["board"] is None:
                    raise click.UsageError("Missing argument 'BOARD' (or --resume ID).",
                                           click.get_current_context())
                rv = f(**kw)
            except (KeyboardInterrupt, click.exceptions.Abort):
                rec.end("interrupted", 130, "interrupted (Ctrl-C)")
                raise
            except CliError as exc:
                rec.end("error", exc.code, str(exc))
                raise
            except click.ClickException as exc:
                rec.end("error", 2, exc.format_message())
                raise
            except SystemExit as exc:   # (rich ends a print into a closed pipe so)
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
                rec.end("done" if code in (0, 1) else "error", code, f"exited {code}")
                raise
            except Exception as exc:
                rec.end("error", 3, f"internal error: {type(exc).__name__}: {exc}")
                raise
            else:
                rec.end("done", rv if isinstance(rv, int) else 0)
                return rv
            finally:
                rec.close()
        return wrapper
    return deco


def _not_recorded(kw, why, option):
    given = [o for o, k in (("--db", "db_path"), ("--web", "web_addr"), ("--resume", "resume_id"))
             if kw.get(k)]
    if given:
        raise CliError(f"{option} records nothing in the results database: {given[0]} does not "
                       f"go with it")
    kw["no_db"] = True


class Recording:
    """One command's run in the database; every method is a no-op with --no-db."""

    def __init__(self, kind, db=None, resume=None, options=None, web=None):
        self.kind = kind
        self.db = db
        self.resume = resume          # the recorded run being resumed (a dict), or None
        self.options = options or {}
        self.web = web                # (host, port) to serve, or None
        self.writer = None
        self.web_proc = None
        self._end = None              # how to finish: set by the command's report
        self.fuzz = None              # a campaign's FuzzRecorder
        self.fuzz_summary = (None, None, None)
        self.summary = None           # replay, clientcheck: the run's summary

    @classmethod
    def from_options(cls, kind, kw, resumable, outputs):
        from tetra_conformance.conformance.resultsdb import DBError, ResultsDB, default_path
        db_path, no_db = kw.pop("db_path", None), kw.pop("no_db", False)
        web, resume_id = kw.pop("web_addr", None), kw.pop("resume_id", None)
        if no_db and (web or resume_id):
            raise CliError(f"{'--web' if web else '--resume'} reads the results database: "
                           f"it does not go with --no-db")
        if no_db:
            return cls(kind)
        web = _web_value(web) if web else None
        path = db_path or default_path()
        try:
            db = ResultsDB(path, create=resume_id is None)
        except DBError as exc:
            raise CliError(str(exc)) from None
        rec = cls(kind, db, web=web)
        if resume_id is not None:
            rec.resume = rec._load_resume(resume_id, kw, resumable, outputs)
        rec.options = {k: _jsonable(kw[k]) for k in resumable if k in kw}
        rec.options["cwd"] = os.getcwd()
        if web:
            rec._start_web()
        return rec

    # --- resume -------------------------------------------------------------------------------

    def _load_resume(self, run_id, kw, resumable, outputs):
        from tetra_conformance.conformance.resultsdb import DBError
        from tetra_conformance.conformance.resultsdb.read import get_run
        try:
            run = get_run(self.db, run_id)
        except DBError as exc:
            raise CliError(str(exc)) from None
        if run["kind"] != self.kind:
            raise CliError(f"{self.db.path}: run {run_id} is a {run['kind']} run, not {self.kind}")
        if run["status"] != "interrupted":
            raise CliError(f"{self.db.path}: run {run_id} is {run['status']}: only an interrupted "
                           f"run can be resumed")
        ctx = click.get_current_context()
        opts = run.get("options") or {}
        if kw.get("board") not in (None, opts.get("board")):
            raise CliError(f"run {run_id} is of the {opts.get('board')} board, not {kw['board']}")
        given = [p.opts[0] for p in ctx.command.params if p.name in resumable and p.name != "board"
                 and ctx.get_parameter_source(p.name) == click.core.ParameterSource.COMMANDLINE]
        if given:
            raise CliError(f"--resume {run_id} repeats the run's recorded options: give only "
                           f"outputs ({', '.join(sorted(outputs))}) with it, not {', '.join(given)}")
        cwd = opts.get("cwd")
        for k in resumable:
            if k not in opts:
                continue
            v = opts[k]
            if isinstance(v, list):
                v = tuple(v)
            if k in PATH_OPTIONS and isinstance(v, str) and cwd and not os.path.isabs(v) \
                    and os.path.realpath(cwd) != os.path.realpath(os.getcwd()) and _looks_like_path(k, v):
                v = os.path.join(cwd, v)
            kw[k] = v
        return run

    # --- the run ------------------------------------------------------------------------------

    def begin(self, meta, total=None, commit_every_s=0.0):
        if self.db is None or self.writer is not None:
            return
        from tetra_conformance.spec.tool_version import tool_version
        from tetra_conformance.conformance.resultsdb import DBError, RunWriter
        meta = dict(meta, tool_version=meta.get("tool_version") or tool_version())
        try:
            if self.resume is not None:
                self.writer = RunWriter.claim(self.db, self.resume["id"], commit_every_s=commit_every_s,
                                              warn=_warn)
            else:
                self.writer = RunWriter.begin(self.db, self.kind, meta, total=total,
                                              options=self.options, commit_every_s=commit_every_s,
                                              warn=_warn)
        except DBError as exc:
            raise CliError(str(exc)) from None
        where = f"run {self.writer.id} in {self.db.path}"
        if self.resume is not None:
            _note(f"resuming {where}")
        if self.web_proc is not None:
            _note(f"live page: {self.web_url}/runs/{self.writer.id}")
        self.run_id = self.writer.id

    def end(self, status, code, error=None):
        w = self.writer
        if w is None:
            return
        self.writer = None
        if status == "done" and code not in (0, 1):
            status = "error"
        error = None if status == "done" else error
        if self._end is not None:
            self._end(w, status, code, error)
        elif self.fuzz is not None:
            s, summary, campaign = self.fuzz_summary
            self.fuzz.finish(summary, code, campaign, status, error, s)
        else:
            w.finish(status, code, error, **({"summary": self.summary} if self.summary else {}))

    # --- check --------------------------------------------------------------------------------

    def check_cases(self, cases, meta):
        """-> the cases to run (a resumed run: those it did not reach); begins the run."""
        self.seq = {c.id: i for i, c in enumerate(cases)}
        todo = cases
        if self.resume is not None:
            from tetra_conformance.conformance.resultsdb.check_runs import recorded_ids
            done = recorded_ids(self.db, self.resume["id"])
            todo = [c for c in cases if c.id not in done]
            if not todo:
                raise CliError(f"run {self.resume['id']} recorded every case: nothing to resume")
            _note(f"{len(cases) - len(todo)} of {len(cases)} cases recorded; running the "
                  f"{len(todo)} it did not reach")
        self.begin(meta, total=len(cases))
        return todo

    def check_progress(self, inner):
        """run_cases' progress callback, recording each case as it ends."""
        w = self.writer
        if w is None:
            return inner
        import time
        from tetra_conformance.conformance.resultsdb.check_runs import case_row
        started = {}

        def progress(case, result):
            if result is None:
                started[case.id] = w.elapsed()
                w.update(current=case.id)
                w.flush()
            else:
                row, exchanges = case_row(result.to_json(), round(started.get(case.id, w.elapsed()), 6))
                w.case(self.seq.get(case.id, len(self.seq)), row, exchanges)
                w.update(current=None, heartbeat=time.time())
                w.flush()
            inner(case, result)
        return progress

    def check_whole(self, results, meta):
        """A resumed run's results are the recorded ones and these, in the suite's order; its
        meta the recorded run's (its start, its label), with this session's end."""
        if self.resume is None or self.db is None:
            return results, meta
        from tetra_conformance.conformance.resultsdb import DBError
        from tetra_conformance.conformance.resultsdb.check_runs import export, results_from
        try:
            old = export(self.db, self.resume["id"])
        except DBError as exc:
            raise CliError(str(exc)) from None
        fresh = {r.case.id for r in results}
        every = results_from([c for c in old["cases"] if c["id"] not in fresh],
                             old.get("deaths") or ()) + results
        every.sort(key=lambda r: self.seq.get(r.case.id, len(self.seq)))
        merged = dict(meta)
        # the deaths of the whole run: the recorded session's where its report got written (a
        # killed session's cases keep only their death's site), then this session's
        merged["deaths"] = list(old.get("deaths") or []) + list(meta.get("deaths") or [])
        for k in ("started", "label"):
            if old.get(k) is not None:
                merged[k] = old[k]
        merged["duration_s"] = round((self.writer.elapsed() if self.writer else 0.0), 3)
        return every, merged

    def check_report(self, report):
        """The whole run's report (what --json writes): stored when the command ends."""
        from tetra_conformance.conformance.resultsdb.check_runs import exchange_rows, run_fields

        def finish(w, status, code, error):
            w.run_exchanges(exchange_rows(report.get("restore_frames") or []))
            w.finish(status, code, error, **run_fields(report))
        self._end = finish

    # --- fuzz ---------------------------------------------------------------------------------

    def sharded(self, meta, cases):
        """A campaign sharded over a cluster: one run, its exit and status (the shards' cases
        are not recorded one by one, and it cannot be resumed)."""
        if self.resume is not None:
            raise CliError("--resume goes on with a campaign of one process, not a sharded one")
        self.begin(meta, total=cases)

    def fuzz_begin(self, meta, cases, duration, model):
        """-> (on_case listener or None, ResumePoint or None); begins the run."""
        if self.db is None:
            return None, None
        from tetra_conformance.conformance.resultsdb.fuzz_runs import COMMIT_EVERY_MODEL_S, FuzzRecorder
        from tetra_conformance.fuzz import resume as fuzz_resume
        from tetra_conformance.fuzz.campaign import replay_command
        point, numbered = None, {}
        if self.resume is not None:
            point, numbered = self._resume_point(model)
        self.begin(meta, total=None if duration is not None else cases,
                   commit_every_s=COMMIT_EVERY_MODEL_S if model else 0.0)
        if point is not None:
            self._forget_after(point.first_case)
        board = meta.get("board")
        self.fuzz = FuzzRecorder(self.writer, fuzz_resume.finding_to_json,
                                 fuzz_resume.checkpoint, lambda path: replay_command(board, path, meta),
                                 numbered)
        return self.fuzz.on_case, point

    def _resume_point(self, model):
        from tetra_conformance.conformance.resultsdb import DBError
        from tetra_conformance.conformance.resultsdb.fuzz_runs import recorded_findings
        from tetra_conformance.fuzz.resume import ResumePoint, finding_from_json
        run = self.resume
        state = run.get("state")
        if not isinstance(state, dict) or not isinstance(state.get("next_case"), int):
            raise CliError(f"run {run['id']} recorded no case to go on from: run it again instead")
        try:
            found = recorded_findings(self.db, run["id"])
            objs = [(n, status, finding_from_json(d)) for n, status, d in found]
        except DBError as exc:
            raise CliError(str(exc)) from None
        except (KeyError, TypeError, ValueError) as exc:
            raise CliError(f"{self.db.path}: run {run['id']}: a recorded finding cannot be read "
                           f"({type(exc).__name__}: {exc})") from None
        point = ResumePoint(state, [f for _, s, f in objs if s == "confirmed"],
                            [f for _, s, f in objs if s != "confirmed"],
                            float(run.get("elapsed_s") or 0.0), rebuilt=model)
        return point, {id(f): n for n, _, f in objs}

    def _forget_after(self, first_case):
        """Rows of cases at or after the resume point (written after its last checkpoint) go:
        those cases run again."""
        def forget(c):
            rid = self.writer.id
            c.execute("DELETE FROM exchanges WHERE run = ? AND case_seq >= ?", (rid, first_case))
            c.execute("DELETE FROM cases WHERE run = ? AND seq >= ?", (rid, first_case))
            c.execute("UPDATE runs SET done = ? WHERE id = ?", (first_case, rid))
        self.db.write(forget)

    def fuzz_report(self, s, summary, campaign):
        """The campaign's summary as --json has it (without its findings: they are rows)."""
        self.fuzz_summary = (s, summary, campaign)

    # --- replay and clientcheck --------------------------------------------------------------

    def replay_file(self, index, path, report, error=None):
        """One capture replayed: a case (the file) and a finding per violation, committed."""
        w = self.writer
        if w is None:
            return
        import shlex
        violations = list(getattr(report, "violations", None) or [])
        stopped = getattr(report, "stopped", None)
        verdict = "fail" if error or stopped is not None or violations else "pass"
        detail = error or (f"cut short at byte {stopped.offset}: {stopped.reason}" if stopped is not None
                           else f"{len(violations)} violation(s)")
        w.case(index, {"id": str(path), "title": "capture", "verdict": verdict,
                       "rule": violations[0].rule if violations else None, "detail": detail,
                       "extra": {"violations_per_rule": dict(getattr(report, "by_rule", {}) or {})}})
        board = (getattr(report, "meta", None) or {}).get("board")
        if board and not getattr(self, "_board", None):
            self._board = board
            w.update(board=str(board))
        replay = f"tetra-conform replay {shlex.quote(str(path))}"
        for v in violations:
            self._n = getattr(self, "_n", 0) + 1
            w.finding(self._n - 1, {"status": "confirmed", "rule": v.rule, "cause": v.command,
                                    "detail": v.detail, "case_index": index,
                                    "input": bytes.fromhex(v.hex), "got": v.around, "replay": replay,
                                    "file": str(path), "data": v.to_json()})
        w.flush()

    def replay_summary(self, summary):
        self.summary = summary

    def clientcheck_result(self, checker, client, failures):
        w = self.writer
        if w is None:
            return
        for n, v in enumerate(checker.violations):
            w.finding(n, {"status": "confirmed", "rule": v.rule, "cause": v.level, "detail": v.detail,
                          "input": bytes.fromhex(v.frame), "replay": None, "data": v.to_json()})
        verdict = "fail" if failures or checker.failed() else "pass"
        w.case(0, {"id": "client run", "title": " ".join(client.get("argv") or []), "verdict": verdict,
                   "rule": failures[0][0] if failures else (checker.violations[0].rule
                                                            if checker.violations else None),
                   "detail": "; ".join(d for _, d in failures) or f"{len(checker.violations)} violation(s)",
                   "extra": {"client": client}})
        self.summary = {"frames": checker.frames, "violations": len(checker.violations),
                        "client": client, "client_failures": [list(f) for f in failures]}

    # --- the live page ------------------------------------------------------------------------

    def _start_web(self):
        from tetra_conformance.conformance.web.child import WebError, start_child
        host, port = self.web
        try:
            self.web_proc, self.web_url = start_child(self.db.path, host, port)
        except WebError as exc:
            raise CliError(str(exc)) from None

    def close(self):
        if self.web_proc is not None:
            from tetra_conformance.conformance.web.child import stop_child
            stop_child(self.web_proc)
            self.web_proc = None
        if self.db is not None:
            self.db.close()


PATH_OPTIONS = {"profile_path", "baseline_path", "findings_dir"}


def _looks_like_path(key, v):
    return key != "profile_path" or os.sep in v or v.endswith(".toml")


def _jsonable(v):
    return list(v) if isinstance(v, tuple) else v


def _warn(text):
    click.echo(f"warning: {text}", err=True)


def _note(text):
    click.echo(text, err=True)
