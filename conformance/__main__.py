from tetra_conformance.conformance.cli import run

run()
