"""The TETRA-DS V protocol grammar: the single source of truth for every command and response."""
from .command import ALL_REVISIONS, MANUAL, REV_240125
from .grammar import BOARDS, Decoded, GrammarError, SerialGrammar, serial_grammar
from .profile import Profile, ProfileError, default_profile, load_profile
from .stream import Frame, FramingError, StreamDecoder, split_frames

__all__ = ["ALL_REVISIONS", "MANUAL", "REV_240125", "BOARDS", "Decoded", "GrammarError",
           "SerialGrammar", "serial_grammar", "Profile", "ProfileError", "default_profile",
           "load_profile", "Frame", "FramingError", "StreamDecoder", "split_frames"]
