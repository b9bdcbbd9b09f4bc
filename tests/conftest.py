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
