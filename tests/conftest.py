import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

REPO = Path(__file__).resolve().parent.parent
# The project's shared material sits beside the checkout (../shared); TETRA_SHARED overrides.
SHARED = Path(os.environ.get("TETRA_SHARED", REPO.parent / "shared"))
VECTORS = SHARED / "vectors" / "seed-examples.json"

settings.register_profile("ci", max_examples=60, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=100, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session")
def vectors():
    if not VECTORS.exists():
        pytest.fail(f"seed vectors not found at {VECTORS} (set TETRA_SHARED to the shared/ folder)")
    return json.loads(VECTORS.read_text())
