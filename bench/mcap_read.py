"""The bare mcap reader iterating a file's messages: the yardstick of the replay figures (what
reading alone costs; replay judges every byte on top of it). Nothing of tetra-conformance is
imported.

    python bench/mcap_read.py FILE      # prints the bytes of message data read
"""
import sys

from mcap.records import Message
from mcap.stream_reader import StreamReader


def message_bytes(path) -> int:
    with open(path, "rb") as f:
        return sum(len(r.data) for r in StreamReader(f).records if isinstance(r, Message))


if __name__ == "__main__":
    print(message_bytes(sys.argv[1]))
