"""The results database's tables, its version, and how an older file is brought forward.

`PRAGMA application_id` marks the file as ours; `PRAGMA user_version` is the schema version.
A migration only adds (tables, columns, indexes): nothing recorded is dropped. Every table and
column a user may query is documented in the README ("Results database")."""
from __future__ import annotations

APPLICATION_ID = 0x54455452   # "TETR"
SCHEMA_VERSION = 1

TABLES = {
    "runs": """
CREATE TABLE runs (
    id           INTEGER PRIMARY KEY AUTOINCREMENT,
    kind         TEXT NOT NULL,          -- check | fuzz | replay | clientcheck
    board        TEXT,
    target       TEXT,
    label        TEXT,                   -- the device label (--label, else what VR answers)
    profile      TEXT,
    revision     TEXT,
    faults       TEXT,                   -- JSON list (reference targets' seeded faults)
    tool_version TEXT,
    seed         INTEGER,
    started      TEXT,                   -- UTC, ISO 8601
    ended        TEXT,
    status       TEXT NOT NULL,          -- running | done | interrupted | error
    exit_code    INTEGER,
    total        INTEGER,                -- cases planned (NULL: a run bounded by time)
    done         INTEGER NOT NULL DEFAULT 0,   -- cases recorded
    current      TEXT,                   -- the case in flight
    elapsed_s    REAL NOT NULL DEFAULT 0,      -- seconds run, over every session
    summary      TEXT,                   -- JSON: the run's summary as its --json has it
    error        TEXT,                   -- why it ended badly
    options      TEXT,                   -- JSON: the command's options (what --resume repeats)
    state        TEXT,                   -- JSON: where a campaign is (what --resume continues)
    progress     TEXT,                   -- JSON: causes and findings so far (the live page)
    extra        TEXT,                   -- JSON: every other field of the run's --json
    command      TEXT,                   -- the command line
    pid          INTEGER,
    host         TEXT,
    pid_start    TEXT,                   -- the process's start time (a pid reused is not it)
    heartbeat    REAL,                   -- unix time of the last write
    resumed      INTEGER NOT NULL DEFAULT 0    -- times --resume continued it
)""",
    "cases": """
CREATE TABLE cases (
    run          INTEGER NOT NULL REFERENCES runs(id),
    seq          INTEGER NOT NULL,       -- order in the run (fuzz: the case number)
    id           TEXT NOT NULL,          -- DRV-BE-004; fuzz: the case number
    title        TEXT,                   -- fuzz: the input's kind
    level        TEXT,                   -- MUST | SHOULD (fuzz: NULL)
    verdict      TEXT NOT NULL,          -- pass | fail | non-strict | skipped
    rule         TEXT,                   -- the rule id it failed by
    cause        TEXT,                   -- what the failure means (fuzz: the cause it is counted under)
    detail       TEXT,
    step         TEXT,                   -- setup | test | restore: where it failed
    command      TEXT,
    started_s    REAL,                   -- seconds after the run started
    seconds      REAL,                   -- how long it took
    response_ms  REAL,                   -- first byte of its first answer
    extra        TEXT,                   -- JSON: the case's other fields of the run's --json
    PRIMARY KEY (run, seq)
)""",
    "exchanges": """
CREATE TABLE exchanges (
    run          INTEGER NOT NULL REFERENCES runs(id),
    case_seq     INTEGER,                -- NULL: the run's own (its final restore)
    n            INTEGER NOT NULL,       -- order within the case
    direction    TEXT NOT NULL,          -- sent | received
    step         TEXT,                   -- setup | test | restore
    command      TEXT,
    t            REAL,                   -- seconds after the run started (received: + first byte)
    data         BLOB NOT NULL,
    first_byte_ms REAL,                  -- received: after sending
    last_byte_ms REAL,
    max_gap_ms   REAL,
    extra        TEXT                    -- JSON: the frame's other fields (pieces: the lengths it was written in)
)""",
    "findings": """
CREATE TABLE findings (
    run          INTEGER NOT NULL REFERENCES runs(id),
    n            INTEGER NOT NULL,       -- order found
    status       TEXT NOT NULL,          -- confirmed | unconfirmed
    rule         TEXT NOT NULL,
    cause        TEXT,                   -- fuzz: the cause class (what was expected, how it went away)
    detail       TEXT,
    case_index   INTEGER,                -- fuzz: the case that showed it first
    count        INTEGER NOT NULL DEFAULT 1,
    input        BLOB,                   -- fuzz: the shrunk input; replay/clientcheck: the frame
    expected     TEXT,                   -- JSON
    got          TEXT,                   -- JSON
    replay       TEXT,                   -- the command that shows it again
    file         TEXT,                   -- its finding file, or the capture
    data         TEXT,                   -- JSON: the whole finding
    PRIMARY KEY (run, n)
)""",
}

INDEXES = {
    "exchanges_by_case": "CREATE INDEX exchanges_by_case ON exchanges (run, case_seq, n)",
    "runs_by_board": "CREATE INDEX runs_by_board ON runs (board, target, kind, id)",
}

# version -> the statements that bring a file at that version to the next one. Additions only.
MIGRATIONS: dict[int, list[str]] = {}


def create(conn):
    for ddl in TABLES.values():
        conn.execute(ddl)
    for ddl in INDEXES.values():
        conn.execute(ddl)
    conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")


def expected_columns() -> dict[str, list[str]]:
    """Table -> its columns, from the CREATE statements above."""
    out = {}
    for name, ddl in TABLES.items():
        cols = []
        for line in ddl.split("(", 1)[1].splitlines():
            word = line.strip().split(" ")[0]
            if word and word.isidentifier() and word.upper() not in ("PRIMARY", "REFERENCES"):
                cols.append(word)
        out[name] = cols
    return out
