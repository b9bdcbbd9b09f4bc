"""Reference implementations: sans-I/O models of the boards and the TCP module, and servers."""
