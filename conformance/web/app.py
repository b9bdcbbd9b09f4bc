"""The web server of the pages (Starlette's routing, served by uvicorn, whose HTTP parser is
h11's): `/` the runs, `/runs/ID` one run, `/runs/ID/live` its changing part as JSON (the
page's script asks for it every second), `/runs/ID/cases/SEQ` a check case's page. One
connection to the database, read between the run's writes (WAL: readers never block it)."""
from __future__ import annotations

from tetra_conformance.conformance.resultsdb import DBError, ResultsDB

from . import pages

CSP = ("default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
       "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
HEADERS = {"Content-Security-Policy": CSP, "X-Content-Type-Options": "nosniff",
           "Cache-Control": "no-store", "Referrer-Policy": "no-referrer"}


def make_app(db_path):
    from starlette.applications import Starlette
    from starlette.responses import HTMLResponse, JSONResponse, Response
    from starlette.routing import Route

    db = ResultsDB(db_path, create=False)

    def html(text, status=200):
        return HTMLResponse(text, status, headers=HEADERS)

    def failed(exc):
        return html(pages._page("error", f"<h1>The results database cannot be read</h1>"
                                         f"<p>{pages.E(str(exc))}</p>"), 500)

    async def index(request):
        try:
            return html(pages.index_page(db))
        except DBError as exc:
            return failed(exc)

    async def index_live(request):
        try:
            runs = pages.read.list_runs(db, last=200)
            return JSONResponse({"html": pages.index_live(db, runs),
                                 "running": any(r["status"] == "running" for r in runs)},
                                headers=HEADERS)
        except DBError as exc:
            return JSONResponse({"html": pages.E(str(exc)), "running": False}, 500, headers=HEADERS)

    async def run(request):
        try:
            return html(pages.run_page(db, request.path_params["run_id"]))
        except DBError as exc:
            return html(pages._page("no such run", f"<h1>{pages.E(str(exc))}</h1>"), 404) \
                if "no run" in str(exc) else failed(exc)

    async def run_live(request):
        try:
            r = pages.read.get_run(db, request.path_params["run_id"])
            return JSONResponse({"html": pages.run_live(db, r), "running": r["status"] == "running",
                                 "done": r.get("done"), "total": r.get("total")}, headers=HEADERS)
        except DBError as exc:
            return JSONResponse({"html": pages.E(str(exc)), "running": False}, 404, headers=HEADERS)

    async def case(request):
        try:
            text = pages.check_case_page(db, request.path_params["run_id"], request.path_params["seq"])
        except DBError as exc:
            return failed(exc)
        return html(text) if text else html(pages._page("no such case", "<h1>no such case</h1>"), 404)

    async def css(request):
        return Response(pages.CSS, media_type="text/css", headers=HEADERS)

    async def js(request):
        return Response(pages.LIVE_JS, media_type="text/javascript", headers=HEADERS)

    app = Starlette(routes=[
        Route("/", index), Route("/live", index_live),
        Route("/runs/{run_id:int}", run), Route("/runs/{run_id:int}/live", run_live),
        Route("/runs/{run_id:int}/cases/{seq:int}", case),
        Route("/static/site.css", css), Route("/static/live.js", js)])
    app.state.db = db
    return app
