"""The results database: every run of check, fuzz, replay and clientcheck kept in one SQLite
file (`./tetra-results.sqlite`, `--db FILE`, `TETRA_DB`), each case committed as it ends.

- store.py: opening (refusals, WAL, migrations), writes retried while another run holds the lock
- schema.py: the tables and their version
- writer.py: one run's rows as it goes
- check_runs.py / fuzz_runs.py: a check run's and a campaign's rows, and back to their --json
- read.py: the runs listed and shown (`runs`, the web pages)
- liveness.py: a run whose process is gone reads as interrupted
"""
from .store import DEFAULT_PATH, ENV, DBError, ResultsDB, default_path
from .writer import RunWriter

__all__ = ["DEFAULT_PATH", "ENV", "DBError", "ResultsDB", "RunWriter", "default_path"]
