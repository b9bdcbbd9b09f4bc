"""pytest plugin: `pytest --tetra-board=drive [--tetra-target=...]` runs the conformance cases
as pytest items. Without --tetra-board it adds nothing to a test run."""
from __future__ import annotations


def pytest_addoption(parser):
    group = parser.getgroup("tetra-conformance")
    group.addoption("--tetra-board", choices=("power", "drive", "tcp"), default=None,
                    help="run the conformance cases for this board as pytest items")
    group.addoption("--tetra-target", default="reference",
                    help="target: reference, a serial device or pyserial URL, or HOST:PORT")
    group.addoption("--tetra-profile", default=None, help="device profile (TOML)")
