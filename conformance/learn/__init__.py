"""Learn a device's profile by asking it (`tetra-conform profile learn`).

The probes (serial_probes.py, tcp_probes.py) send requests that change nothing the device stores
and turn what came back into Findings; profile_file.py picks the closest named profile and writes
only what differs, each setting with its evidence; diff.py compares two profiles.
"""
from .findings import Finding, LearnError
from .profile_file import closest_base, render_profile
from .serial_probes import learn_serial
from .tcp_probes import learn_tcp

__all__ = ["Finding", "LearnError", "closest_base", "render_profile", "learn_serial", "learn_tcp"]
