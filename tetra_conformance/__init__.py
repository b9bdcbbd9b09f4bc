"""tetra-conformance: one namespace for the grammar (`spec`), the suite and reference boards
(`conformance`), `fuzz` and `captures`.

Installed from a wheel the four packages sit inside this folder. In a source tree they stand
beside it (the layout the project keeps), so the tree's root joins this package's path: a
checkout or a git worktree then imports its own code, whatever else is installed.
"""
import os as _os

_here = _os.path.dirname(_os.path.abspath(__file__))
if not _os.path.isdir(_os.path.join(_here, "spec")):
    __path__.append(_os.path.dirname(_here))  # noqa: F821  (a package's __path__)
