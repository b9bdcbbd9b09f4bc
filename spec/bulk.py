"""Many request frames judged at once with numpy: which are clean, and of which command.

Why: a frame judged in Python costs a microsecond or more however it is written (the XOR of
its LRC alone is a loop over its bytes), and traffic whose frames all differ gets no help from
a cache. Over a whole buffer, numpy finds every ETX, XORs every frame (`bitwise_xor.reduceat`)
and reads every decimal field in a few vector operations.

What it answers is exactly `clean_request(raw, board)` of the generated decoders
(spec/compiled.py): the command's code where the grammar finds the frame wholly valid, nothing
otherwise. It is made from the same declarations and the same dispatch table (the generated
check functions' own), with one template per field *shape*, as spec/compiled.py has: a
command without fields (a poll), and a payload of decimal fields between ';' (BE, BH, PE, CX,
LD ...) with their declared ranges. Every other command, and anything it cannot be sure of (a
number of more than 18 digits), it hands to the generated check function frame by frame. It
never writes an error: whoever uses it gives the frames it does not call clean to the exact
path, which does. tests/test_bulk.py holds it to clean_request on any bytes.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .fields import Dec
from .framing import ETX, STX

NOT_CLEAN = -1   # the grammar finds something wrong (or this is no request of the board)
ASK = -2         # not decided here: ask the generated check function
_MINUS, _SEMI, _ZERO = ord("-"), ord(";"), ord("0")
_B, _V = ord("B"), ord("V")


PAD = bytes(8)   # zero bytes after a buffer's end: a template may look a few bytes past a frame


class Bytes:
    """A buffer as numpy sees it, with what the decimal template reads of every byte, made
    once per buffer however many commands ask. `padded`: the bytes already followed by PAD
    (no copy is made to add it)."""

    def __init__(self, data, padded=False):
        if padded:
            self.a = np.frombuffer(data, np.uint8)
            self.size = len(data) - len(PAD)
            self._data = None
        else:
            self._data = data if isinstance(data, bytes) else bytes(data)
            self.a = np.frombuffer(self._data + PAD, np.uint8)
            self.size = len(self._data)
        self._dec = None
        self._words = None

    def word_at(self, pos):
        """The eight bytes from each position as one little-endian word, from two aligned
        words each (a gather of aligned words is the cheap one)."""
        if self._words is None:
            a = self.a
            whole = np.empty((len(a) + 15) // 8, np.uint64)
            as_bytes = whole.view(np.uint8)
            as_bytes[:len(a)] = a
            as_bytes[len(a):] = 0
            self._words = whole
        w = self._words
        i = pos >> 3
        shift = ((pos & 7) * 8).astype(np.uint64)
        lo, hi = w[i] >> shift, w[i + 1]
        # hi << (64 - shift), where a shift of 64 would be 0 (numpy leaves it to the CPU)
        return lo | np.where(shift == 0, np.uint64(0), (hi << np.uint64(1)) << (np.uint64(63) - shift))

    def view(self, lo: int, hi: int) -> "Bytes":
        """Bytes lo..hi of this buffer as one of its own, without a copy (what follows hi in
        this buffer stands for the padding)."""
        out = Bytes.__new__(Bytes)
        out.a = self.a[lo:hi + len(PAD)]
        out.size = hi - lo
        out._data = out._dec = out._words = None
        return out

    @property
    def data(self) -> bytes:
        if self._data is None:
            self._data = self.a[:self.size].tobytes()
        return self._data

    def decimal_tables(self):
        """(one running count of three things, packed: bytes that are neither a digit, ';'
        nor '-' (bits 0-20), '-' (21-41), ';' (42-62); the positions of ';'): what the decimal
        template asks of every byte, made once per buffer however many commands ask.
        RequestChecker.codes judges a buffer over COUNT_SPAN bytes through views of it."""
        if self._dec is None:
            a = self.a
            assert len(a) <= COUNT_SPAN + 64, "judge a large buffer through views of it"
            digit = (a - _ZERO) < 10
            semi = a == _SEMI
            minus = a == _MINUS
            packed = (~(digit | semi | minus)).astype(np.int64)
            packed[minus] = 1 << 21
            packed[semi] = 1 << 42
            counts = np.empty(len(a) + 1, np.int64)
            counts[0] = 0
            np.cumsum(packed, out=counts[1:])
            self._dec = (counts, np.flatnonzero(semi))
        return self._dec


COUNT_SPAN = (1 << 21) - 128  # the most bytes a packed running count holds apart
_OTHER, _MINUSES, _SEMIS = 0, 21, 42
_FIELD = (1 << 21) - 1


def _count(counts, lo, hi, which):
    """How many of `which` (_OTHER, _MINUSES, _SEMIS) lie in [lo, hi) (hi >= lo)."""
    return ((counts[hi] - counts[lo]) >> which) & _FIELD


def _running_count(mask):
    """out[i] = how many of mask[:i] are set."""
    out = np.empty(len(mask) + 1, np.int32)
    out[0] = 0
    np.cumsum(mask, out=out[1:], dtype=np.int32)
    return out


class RequestChecker:
    """For one grammar and board (None: any, as SerialGrammar.decode reads a frame without
    one): `codes(buf, starts, lengths)` -> per frame the index of its command in `names`,
    NOT_CLEAN, or ASK."""

    def __init__(self, grammar, board):
        gen = grammar.generated
        self.board = board
        self.clean_request = gen.clean_request
        table = gen.request_checks[board]   # code bytes -> declaration, as clean_request looks
        self.names = [cmd.code for cmd in table.values()]
        self._index = {code: i for i, code in enumerate(self.names)}
        self._shapes = [_shape(cmd) for cmd in table.values()]
        self._code_len = np.array([len(k) for k in table], np.int64)
        # the generated dispatch: a 3-character code first where one starts so, else 2
        self._two = np.full(1 << 16, NOT_CLEAN, np.int32)
        threes = {}
        for i, key in enumerate(table):
            if len(key) == 2:
                self._two[(key[0] << 8) | key[1]] = i
            else:
                threes[(key[0] << 16) | (key[1] << 8) | key[2]] = i
        self._three_keys = np.array(sorted(threes), np.int64)
        self._three_idx = np.array([threes[k] for k in sorted(threes)], np.int32)
        self._starts_three = np.zeros(1 << 16, bool)   # two bytes some 3-character code begins with
        for k in threes:
            self._starts_three[k >> 8] = True

    def codes(self, buf: Bytes, starts, lengths, xor=None, whole=None):
        """starts, lengths (int64): frames as a stream decoder cut them or a piece holds them.
        xor: each frame's XOR if the caller has it (frame_xor). whole, if given: the most
        bytes a frame may have for its shape to prove it is the one frame a capture decoder
        cuts from it (a longer one is asked about)."""
        if len(starts) > 1 and np.any(starts[1:] < starts[:-1]):
            order = np.argsort(starts, kind="stable")   # in buffer order, for the windows
            out = np.empty(len(starts), np.int32)
            out[order] = self.codes(buf, starts[order], lengths[order],
                                    None if xor is None else xor[order], whole)
            return out
        if xor is None:
            xor = frame_xor(buf, starts, lengths)
        if buf.size > COUNT_SPAN:
            # a window at a time: the templates' tables cost bytes per byte, and their packed
            # counts hold at most COUNT_SPAN apart
            out = np.empty(len(starts), np.int32)
            ends = starts + lengths
            lo = 0
            while lo < len(starts):
                base = int(starts[lo])
                hi = max(int(np.searchsorted(ends, base + COUNT_SPAN // 2, side="right")), lo + 1)
                top = int(ends[hi - 1])
                if top - base > COUNT_SPAN:    # one frame longer than a window: never templated
                    out[lo:hi] = ASK
                else:
                    out[lo:hi] = self.codes(buf.view(base, top), starts[lo:hi] - base,
                                            lengths[lo:hi], xor[lo:hi], whole)
                lo = hi
            return out
        a = buf.a
        n = lengths
        out = np.full(len(starts), NOT_CLEAN, np.int32)
        if not len(starts):
            return out
        # STX, the bytes the LRC covers, the LRC: they XOR to STX exactly when it matches
        ok = (n >= 4) & (a[starts] == STX) & (xor == STX)
        s1 = starts + 1
        ok &= (a[s1] >= 0x41) & (a[np.maximum(starts + n - 2, 0)] == ETX)
        key2 = (a[s1].astype(np.int32) << 8) | a[s1 + 1]
        cmd = self._two[key2]
        three = np.flatnonzero(self._starts_three[key2])
        if len(three):
            k3 = (key2[three].astype(np.int64) << 8) | a[s1[three] + 2]
            at = np.minimum(np.searchsorted(self._three_keys, k3), len(self._three_keys) - 1)
            cmd[three] = np.where(self._three_keys[at] == k3, self._three_idx[at], cmd[three])
        ok &= cmd >= 0
        cmd[~ok] = len(self._shapes)
        for i in np.flatnonzero(np.bincount(cmd, minlength=len(self._shapes) + 1)[:-1]):
            sel = np.flatnonzero(cmd == i)     # the frames of one command, in order
            shape = self._shapes[i]
            if shape is None:
                out[sel] = ASK
                continue
            verdict = _judge_shape(shape, buf, starts[sel], n[sel], int(self._code_len[i]))
            if whole is not None:
                verdict[(verdict == 1) & (n[sel] > whole)] = 2
            out[sel[verdict == 1]] = i
            out[sel[verdict == 2]] = ASK
        return out

    def ask(self, raw: bytes):
        """The generated check function's verdict on one frame: an index into names or None."""
        code = self.clean_request(raw, self.board)
        return None if code is None else self._index[code]

    def index_of(self, code: str) -> int:
        return self._index[code]


def frame_xor(buf: Bytes, starts, lengths):
    """The XOR of each frame's bytes, frames in buffer order and not overlapping (as pieces
    or a decoder's frames lie); a frame of no bytes gets a byte of its neighbour (it is no
    frame anyway)."""
    if not len(starts):
        return np.zeros(0, np.uint8)
    ends = starts + lengths
    if not (np.all(starts[1:] >= ends[:-1]) and np.all(lengths >= 0)):
        raise ValueError("frames overlap or are out of order")
    if ends[-1] == buf.size and np.array_equal(starts[1:], ends[:-1]):
        # back to back to the end (the padding after it is zeros): one row per frame
        return np.bitwise_xor.reduceat(buf.a, starts)
    idx = np.empty(2 * len(starts), np.int64)
    idx[0::2], idx[1::2] = starts, ends
    return np.bitwise_xor.reduceat(buf.a, idx)[0::2]


def _shape(cmd):
    """The template a command's request takes here, or None (the generated function decides)."""
    if cmd.binary_request or cmd.constraints:
        return None
    fields = cmd.request.fields
    if not fields:
        return ("poll",)
    if all(type(f) is Dec and not f.table for f in fields):
        ranges = []
        for f in fields:
            if f.lo is None:
                ranges.append(None)
            elif isinstance(f.lo, int) and isinstance(f.hi, int) and -2**62 < f.lo <= f.hi < 2**62:
                ranges.append((f.lo, f.hi))
            else:
                return None
        return ("decimal", tuple(ranges))
    return None


def _judge_shape(shape, buf, s, n, code_len):
    """Per frame: 1 clean, 0 not, 2 undecided (ask)."""
    if shape[0] == "poll":
        return (n == code_len + 3).astype(np.int8)
    return _decimal(buf, s + 1 + code_len, s + n - 2, shape[1])


def _decimal(buf, ps, pe, ranges):
    """Payloads [ps, pe) read as the generated all-decimal template reads them: only digits,
    ';' and '-', exactly len(ranges) values between ';', each -?[0-9]+ (what int() takes of
    such bytes), each inside its declared range. That is: no other byte; len(ranges) - 1
    ';'; every value at least one digit after its optional '-'; no '-' but those."""
    a = buf.a
    counts, semi_at = buf.decimal_tables()
    nf = len(ranges)
    out = np.zeros(len(ps), np.int8)
    ok = pe - ps >= 2 * nf - 1
    pe_ok = np.where(ok, pe, ps)     # a span that runs backwards counts nothing
    in_span = counts[pe_ok] - counts[ps]
    ok &= ((in_span >> _SEMIS) & _FIELD) == nf - 1
    ok &= (in_span & _FIELD) == 0
    sel = np.flatnonzero(ok)
    if not len(sel):
        return out
    ps, pe = ps[sel], pe[sel]
    j0 = (counts[ps] >> _SEMIS) & _FIELD   # the first ';' at or after ps is semi_at[j0]
    # every value's bytes: row = frame, column = field
    if nf > 1:
        cut = semi_at[j0[:, None] + np.arange(nf - 1)]
        starts = np.concatenate((ps[:, None], cut + 1), axis=1).ravel()
        ends = np.concatenate((cut, pe[:, None]), axis=1).ravel()
    else:
        starts, ends = ps, pe
    neg = a[starts] == _MINUS
    ds = starts + neg
    dl = ends - ds
    value = _digits_value(buf, ds, np.clip(dl, 1, _SWAR_DIGITS))
    value = np.where(neg, -value, value)
    long_, empty = dl > _SWAR_DIGITS, dl < 1
    # field by field (columns of the row-major values): a reduction along a row of two or
    # three costs more than the columns' own operations
    signs = _count(counts, ps, pe, _MINUSES)
    undecided = np.zeros(len(sel), bool)
    shaped = np.ones(len(sel), bool)        # the syntax: whatever the values' lengths
    in_range = np.ones(len(sel), bool)      # only where no value is too long to read here
    for k, rng in enumerate(ranges):
        undecided |= long_[k::nf]
        shaped &= ~empty[k::nf]
        signs -= neg[k::nf]
        if rng is not None:
            v = value[k::nf]
            in_range &= (v >= rng[0]) & (v <= rng[1])
    shaped &= signs == 0     # every '-' begins a value
    out[sel] = np.where(shaped, np.where(undecided, 2, in_range), 0)
    return out


_SWAR_DIGITS = 8   # digits read at once as one 64-bit word

def _digits_value(buf, ds, dl):
    """The value of each run of dl (1..8) ASCII digits at ds: the eight bytes from ds as one
    little-endian word, shifted so the run ends at its top (zeros come in as leading zeros),
    then pairs, quads and the halves combined (the SIMD-within-a-register way)."""
    words = buf.word_at(ds)
    digits = (words - np.uint64(0x3030303030303030)) << ((8 - dl) * 8).astype(np.uint64)
    digits = (digits * np.uint64(10) + (digits >> np.uint64(8))) & np.uint64(0x00FF00FF00FF00FF)
    digits = (digits * np.uint64(100) + (digits >> np.uint64(16))) & np.uint64(0x0000FFFF0000FFFF)
    digits = (digits * np.uint64(10000) + (digits >> np.uint64(32))) & np.uint64(0xFFFFFFFF)
    return digits.astype(np.int64)


def request_run(buf: Bytes, max_frame_len: int):
    """The whole request frames at the start of buf, back to back, as StreamDecoder cuts them
    (spec/stream.py: by the first ETX within max_frame_len bytes, no STX before it, the LRC
    after it; a frame starting `STX B V` is cut by its length instead, so the run ends there).
    -> (starts, lengths, complete): `complete` False where the run ended only for want of
    bytes (the buffer ends inside a frame that may still be one)."""
    size = buf.size
    a = buf.a[:size]
    etx = np.flatnonzero(a == ETX)
    # an LRC that happens to be 0x03 comes right after its ETX, and a payload holds no ETX:
    # in a stream of whole requests these are the ETXs (what is not, the checks below refuse)
    etx = etx[(etx > 0) & (a[np.maximum(etx - 1, 0)] != ETX)]
    starts = np.concatenate(([0], etx[:-1] + 2)).astype(np.int64) if len(etx) else np.zeros(0, np.int64)
    lengths = etx + 2 - starts
    full = buf.a
    good = (lengths >= 4) & (lengths <= max_frame_len + 1) & (etx + 1 < size)
    good &= full[starts] == STX
    b1 = full[starts + 1]
    good &= (b1 >= 0x41) & ~((b1 == _B) & (full[starts + 2] == _V))
    # no STX or ETX between the two: every one is a frame's own, or an LRC
    own = np.zeros(size + 2, bool)
    own[starts] = True
    own[etx] = True
    own[etx + 1] = True
    stray = np.flatnonzero(((a == STX) | (a == ETX)) & ~own[:size])
    stray = stray[stray < (etx[-1] + 2 if len(etx) else 0)]   # after the last ETX: the tail's
    if len(stray):
        good[np.searchsorted(starts, stray, side="right") - 1] = False
    bad = np.flatnonzero(~good)
    k = int(bad[0]) if len(bad) else len(starts)
    end = int(starts[k]) if k < len(starts) else (int(etx[-1]) + 2 if len(etx) else 0)
    if k < len(starts):   # a frame the grammar must look at, unless its LRC is still to come
        complete = bool(etx[k] + 1 < size or lengths[k] > max_frame_len + 1)
    else:                 # what is after the last ETX may still become a frame, if short
        complete = size - end > max_frame_len + 1
    return starts[:k], lengths[:k], complete


class CleanRun(NamedTuple):
    """Frames judged clean at once: (command, count) in the order each first appears."""
    counts: list
    frames: int
    nbytes: int


class RequestRuns:
    """A stream decoder's events with runs of clean requests judged at once: feed it bytes
    as you would feed `decoder`, get a CleanRun for each run and the decoder's own events for
    everything else.

    The decoder is given exactly the pieces it would have been given (the same cuts, the
    same offsets: what it holds, and where a stray run ends, depend on them), only without
    the runs judged here. A run is judged only where the decoder holds nothing, and ends
    before the first frame it cannot call clean; the decoder takes over there."""

    def __init__(self, grammar, board, decoder, run_bytes: int = 1 << 20):
        self.checker = RequestChecker(grammar, board)
        self.decoder = decoder
        self.run_bytes = run_bytes
        self._held: list[bytes] = []   # pieces not yet given to anyone (the decoder holds none)
        self._held_n = 0

    def feed(self, data: bytes) -> list:
        if self.decoder.pending and not self._held:
            return self.decoder.feed(data)
        self._held.append(bytes(data))
        self._held_n += len(data)
        return self._run(False) if self._held_n >= self.run_bytes else []

    def finish(self) -> list:
        """The end of the stream: what is held is judged, then the decoder's flush."""
        out = self._run(True) if self._held else []
        return out + self.decoder.flush()

    def _run(self, final: bool) -> list:
        pieces, self._held, self._held_n = self._held, [], 0
        buf = Bytes(b"".join(pieces))
        starts, lengths, complete = request_run(buf, self.decoder.max_frame_len)
        codes = self.checker.codes(buf, starts, lengths)
        k = _first_unclean(self.checker, buf.data, starts, lengths, codes)
        out = []
        if k:
            used = codes[:k]
            counts = np.bincount(used, minlength=len(self.checker.names))
            present = np.flatnonzero(counts)
            first = sorted((int(np.argmax(used == c)), int(c)) for c in present)  # first seen first
            names = self.checker.names
            end = int(starts[k - 1] + lengths[k - 1])
            out.append(CleanRun([(names[c], int(counts[c])) for _, c in first], k, end))
            self.decoder.skip(end)
        else:
            end = 0
        rest = _cut_pieces(pieces, end)
        if k == len(starts) and not complete and not final:
            self._held, self._held_n = rest, sum(map(len, rest))  # the rest may be a frame yet
            return out
        for i, piece in enumerate(rest):  # the decoder's turn, piece by piece as it came
            out += self.decoder.feed(piece)
            if not self.decoder.pending and i + 1 < len(rest):
                self._held = rest[i + 1:]     # between frames again: back to runs
                self._held_n = sum(map(len, self._held))
                if final:
                    out += self._run(True)
                break
        return out


def _first_unclean(checker, data, starts, lengths, codes) -> int:
    """The index of the first frame not clean (len(codes) if all are), asking the generated
    check function about those the templates left open."""
    bad = np.flatnonzero(codes < 0)
    for i in bad:
        if codes[i] == NOT_CLEAN:
            return int(i)
        s = int(starts[i])
        got = checker.ask(data[s:s + int(lengths[i])])
        if got is None:
            return int(i)
        codes[i] = got
    return len(codes)


def _cut_pieces(pieces, offset):
    """The pieces after `offset` bytes of them, the first cut where the offset falls."""
    for i, p in enumerate(pieces):
        if offset < len(p):
            return [p[offset:]] + pieces[i + 1:] if offset else pieces[i:]
        offset -= len(p)
    return []
