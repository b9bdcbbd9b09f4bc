"""Opening the results database: one SQLite file in WAL mode, checked before it is trusted.

A file that is not SQLite, is another program's database, holds tables, views or triggers this
tool did not make, is corrupt, or comes from a newer tool (a higher schema version) is refused
with one `DBError` line naming the file. An older file is migrated forward (a copy of it kept
first). Writes take the write lock at once (BEGIN IMMEDIATE) and are retried while another run
holds it, so two runs writing one file at once both land."""
from __future__ import annotations

import os
import shutil
import sqlite3
import time
from pathlib import Path

from . import schema

DEFAULT_PATH = "tetra-results.sqlite"
ENV = "TETRA_DB"
BUSY_WAIT_S = 60.0          # how long a write waits for another run's lock before giving up
MAX_VALUE_BYTES = 64 << 20  # a string or blob longer than this is refused (a hostile file)
SQLITE_MAGIC = b"SQLite format 3\x00"
OURS = set(schema.TABLES) | set(schema.INDEXES) | {"sqlite_sequence"}


class DBError(Exception):
    """A results database that cannot be used: one line, naming the file."""


def default_path() -> str:
    return os.environ.get(ENV) or DEFAULT_PATH


class ResultsDB:
    def __init__(self, path, create: bool = True):
        self.path = str(path)
        p = Path(self.path)
        if p.is_dir():
            raise DBError(f"{self.path}: a folder, not a results database file")
        if not p.exists() and not create:
            raise DBError(f"{self.path}: no such results database")
        if p.exists():
            _check_header(p)
        elif not p.absolute().parent.is_dir():
            raise DBError(f"{self.path}: the folder {p.absolute().parent} does not exist")
        try:
            self.conn = sqlite3.connect(self.path, timeout=5.0, isolation_level=None,
                                        check_same_thread=False)
        except sqlite3.Error as exc:
            raise DBError(f"{self.path}: {exc}") from None
        try:
            self._harden()
            self._prepare(create)
        except sqlite3.DatabaseError as exc:
            self.conn.close()
            raise DBError(f"{self.path}: not a usable results database ({exc})") from None
        except DBError:
            self.conn.close()
            raise

    # --- opening ------------------------------------------------------------------------------

    def _harden(self):
        c = self.conn
        c.execute("PRAGMA trusted_schema = OFF")   # nothing in the file runs as code
        c.execute("PRAGMA cell_size_check = ON")   # a damaged page is an error, not a crash
        c.execute("PRAGMA mmap_size = 0")
        if hasattr(c, "setlimit"):
            c.setlimit(sqlite3.SQLITE_LIMIT_LENGTH, MAX_VALUE_BYTES)

    def _prepare(self, create):
        c = self.conn
        app = c.execute("PRAGMA application_id").fetchone()[0]
        version = c.execute("PRAGMA user_version").fetchone()[0]
        objects = c.execute("SELECT type, name FROM sqlite_master").fetchall()
        if app == 0 and version == 0 and not objects:
            if not create:
                raise DBError(f"{self.path}: an empty file, not a results database")
            self._set_wal()
            if self.write(_create_unless_made):
                return
            # another run made the file between our look and our lock: read it as theirs
            app = c.execute("PRAGMA application_id").fetchone()[0]
            version = c.execute("PRAGMA user_version").fetchone()[0]
            objects = c.execute("SELECT type, name FROM sqlite_master").fetchall()
        if app != schema.APPLICATION_ID:
            what = f"application_id 0x{app & 0xFFFFFFFF:08x}" if app else \
                f"tables {', '.join(sorted(n for _, n in objects)[:5])}"
            raise DBError(f"{self.path}: not a tetra-conform results database ({what})")
        if version > schema.SCHEMA_VERSION:
            raise DBError(f"{self.path}: written by a newer tetra-conformance (schema version "
                          f"{version}; this one knows up to {schema.SCHEMA_VERSION}): upgrade "
                          f"tetra-conformance, or give another --db")
        if version < 1:
            raise DBError(f"{self.path}: schema version {version} is not one this tool wrote")
        self._check_objects(objects)
        self._set_wal()
        if version < schema.SCHEMA_VERSION:
            self._migrate(version)
        self._check_columns()

    def _set_wal(self):
        mode = self.conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":   # (a file on a filesystem without shared memory)
            raise DBError(f"{self.path}: cannot use write-ahead logging here (journal mode {mode})")
        self.conn.execute("PRAGMA synchronous = NORMAL")   # WAL: durable up to the last checkpoint
        self.conn.execute("PRAGMA foreign_keys = ON")

    def _check_objects(self, objects):
        for kind, name in objects:
            if kind in ("trigger", "view"):
                raise DBError(f"{self.path}: holds a {kind} {name!r} this tool did not make "
                              f"(refused: it could change what is recorded)")
            if name not in OURS and not str(name).startswith("sqlite_autoindex_"):
                raise DBError(f"{self.path}: holds a {kind} {name!r} this tool did not make")

    def _check_columns(self):
        for table, cols in schema.expected_columns().items():
            have = {r[1] for r in self.conn.execute(f"PRAGMA table_info({table})")}
            if not have:
                raise DBError(f"{self.path}: the table {table!r} is missing")
            missing = [c for c in cols if c not in have]
            if missing:
                raise DBError(f"{self.path}: the table {table!r} lacks the column(s) "
                              f"{', '.join(missing)}")

    def _migrate(self, version):
        """Bring the file forward one version at a time, keeping a copy of it as it was."""
        backup = f"{self.path}.schema{version}.bak"
        self.conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        shutil.copyfile(self.path, backup)
        while version < schema.SCHEMA_VERSION:
            steps = schema.MIGRATIONS.get(version)
            if steps is None:
                raise DBError(f"{self.path}: no migration from schema version {version}")

            def step(c, steps=steps, to=version + 1):
                for sql in steps:
                    c.execute(sql)
                c.execute(f"PRAGMA user_version = {to}")
            self.write(step)
            version += 1
        self.migrated_from = (backup, version)

    # --- use ----------------------------------------------------------------------------------

    def write(self, fn, wait_s: float = BUSY_WAIT_S):
        """fn(conn) inside one transaction that holds the write lock; retried while another
        writer has it, up to `wait_s`."""
        deadline = time.monotonic() + wait_s
        delay = 0.01
        while True:
            try:
                self.conn.execute("BEGIN IMMEDIATE")
            except sqlite3.OperationalError as exc:
                if _busy(exc) and time.monotonic() < deadline:
                    time.sleep(delay)
                    delay = min(delay * 2, 0.5)
                    continue
                raise self._error(exc) from None
            except sqlite3.DatabaseError as exc:
                raise self._error(exc) from None
            try:
                out = fn(self.conn)
                self.conn.execute("COMMIT")
                return out
            except BaseException as exc:
                try:
                    self.conn.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
                if isinstance(exc, sqlite3.OperationalError) and _busy(exc) and time.monotonic() < deadline:
                    time.sleep(delay)
                    continue
                if isinstance(exc, sqlite3.Error):
                    raise self._error(exc) from None
                raise

    def query(self, sql, args=()):
        try:
            return self.conn.execute(sql, args).fetchall()
        except sqlite3.Error as exc:
            raise self._error(exc) from None

    def _error(self, exc):
        return DBError(f"{self.path}: {exc}")

    def close(self):
        try:
            self.conn.close()
        except sqlite3.Error:
            pass


def _create_unless_made(c) -> bool:
    """The tables made under the write lock, unless another run (two started on one new file at
    once) made them first: True where this one did."""
    if c.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()[0]:
        return False
    schema.create(c)
    return True


def _busy(exc) -> bool:
    text = str(exc).lower()
    return "locked" in text or "busy" in text


def _check_header(p: Path):
    try:
        with open(p, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise DBError(f"{p}: {exc.strerror or exc}") from None
    if head and head != SQLITE_MAGIC:
        shown = head[:12].decode("latin-1")
        shown = "".join(ch if ch.isprintable() else "." for ch in shown)
        raise DBError(f"{p}: not an SQLite database (it starts with {shown!r})")
