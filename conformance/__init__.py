"""The conformance suite, its runner, the reference implementations and the command line."""
