import atexit
import json
import os
import shutil
import signal
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

REPO = Path(__file__).resolve().parent.parent
# The manual's and the field's byte-exact frames, kept in the repository with their sources.
VECTORS = REPO / "spec" / "vectors" / "seed-examples.json"

# Runs the tests make (check, fuzz, replay, clientcheck, in-process or as processes) are recorded
# in one results database per test process, in a folder of its own: never in the repository's
# ./tetra-results.sqlite, nor in a database the user's TETRA_DB names.
_RESULTS_DIR = tempfile.mkdtemp(prefix="tetra-test-results-")
os.environ["TETRA_DB"] = os.path.join(_RESULTS_DIR, "results.sqlite")
atexit.register(shutil.rmtree, _RESULTS_DIR, True)

settings.register_profile("ci", max_examples=60, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=100, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# A suite started as a shell's background job (`.ci/run &`) ignores SIGINT, and a program it
# starts would inherit that: the tests that stop a command with Ctrl-C would see it run on.
# A handled signal is reset to the default on exec, an ignored one is not.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session")
def vectors():
    if not VECTORS.exists():
        pytest.fail(f"seed vectors not found at {VECTORS}")
    return json.loads(VECTORS.read_text())


# The suite's longest tests and files (pytest --durations, under load), handed out first, and
# workers that run out of tests take them from a busy worker's queue (xdist's work stealing): a
# long test that came last kept one worker busy alone while the others idled, and with plain
# `load` scheduling a worker kept the long tests it was handed first (under two CPU-bound
# processes: 591 s as collected, 724 s longest first, 529 s longest first with stealing).
LONGEST_FIRST = (
    "test_busy_host.py::test_fuzz_finds_nothing",
    "test_cluster.py::test_replay_and_fuzz_on_a_local_cluster",
    "test_packaging.py",
    "test_fuzz.py::test_every_fault_gives_a_finding_that_replays_and_was_shrunk[drop-answer-tcp]",
    "test_readme.py",
    "test_bulk.py::test_a_summary_is_the_same",
    "test_conformance.py::test_pytest_plugin_runs",
    "test_fuzz.py",
    "test_busy_host.py",
    "test_conformance.py",
    "test_slices.py",
    "test_cluster.py",
    "test_target_deaths.py",
    "test_profile_learn.py",
    "test_clientcheck_corpus.py",
)


def pytest_collection_modifyitems(session, config, items):
    def rank(item):
        node = item.nodeid.rpartition("/")[2]
        return next((i for i, first in enumerate(LONGEST_FIRST) if node.startswith(first)),
                    len(LONGEST_FIRST))
    items.sort(key=rank)   # (stable: the order within a rank is collection's)


@pytest.hookimpl(optionalhook=True)   # (a hook of pytest-xdist's: -n N uses it)
def pytest_xdist_make_scheduler(config, log):
    if config.getoption("dist") == "load":   # -n N's default (and --dist load); others are kept
        from xdist.scheduler import WorkStealingScheduling
        return WorkStealingScheduling(config, log)
    return None
