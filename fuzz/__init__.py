"""Fuzz campaigns against the boards and the TCP module, with the grammar as the oracle."""
