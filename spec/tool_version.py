"""Which tetra-conformance made a file: every report, run record and capture says its version.

Read from the package's dist-info on sys.path, as importlib.metadata finds it (the first on the
path wins); importlib.metadata itself costs ~80 ms of imports, a third of a short command's start.
"""
from __future__ import annotations

import os
import sys

DIST_PREFIX = "tetra_conformance-"


def tool_version() -> str:
    """The installed version; "unknown" where it is not installed."""
    for entry in sys.path:
        try:
            names = os.listdir(entry or ".")
        except OSError:
            continue
        for name in names:
            if name.startswith(DIST_PREFIX) and name.endswith(".dist-info"):
                version = _metadata_version(os.path.join(entry or ".", name, "METADATA"))
                if version:
                    return version
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("tetra-conformance")
    except PackageNotFoundError:
        return "unknown"


def _metadata_version(path) -> str | None:
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                if line.startswith("Version:"):
                    return line.split(":", 1)[1].strip()
                if not line.strip():   # the headers end here
                    break
    except OSError:
        pass
    return None
