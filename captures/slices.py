"""Time slices of one large capture, each replayed as its own task and stitched into exactly
the report a replay of the whole file gives.

A slice is a run of the file's chunks; the summary's chunk index says where each chunk starts
and which times its messages carry. A slice's task replays its chunks from a fresh state and
reads on into the next slice's first chunk. Where two tasks overlap, each notes its
*checkpoints*: pieces before which a link is between exchanges (`idle_key`), with the frames it
keeps for context. From the first checkpoint both tasks share, the two replays go on alike,
so the earlier task's results are kept up to it and the later task's from it.

Whatever the stitch cannot prove sends the capture back to one whole-file task, slower but
never different: no summary, metadata after the first chunk, a message outside every chunk, a
piece later than the layout allows, a link silent for a whole slice, a damaged chunk.
"""
from __future__ import annotations

from bisect import bisect_left
from collections import Counter
from dataclasses import dataclass, field
from operator import itemgetter

from mcap.records import Chunk, Message, Metadata
from mcap.stream_reader import StreamReader

from .reader import READ_ERRORS, CaptureError, ChunkEnd, Meta, Pieces, Stopped, read_capture, read_chunks
from tetra_conformance.spec.stream import STX

from .replay import REORDER_S, LinkMaker, ReplayReport, SerialReplay

SLICE_BYTES = 64 << 20    # file bytes per slice task (a 2 GB day of one link: ~25 tasks)
CHECKPOINTS = 24          # checkpoints noted per link on each side of a cut
SEARCH_PIECES = 64 * CHECKPOINTS  # pieces looked at for them before giving up (a babbling link)
MAX_OVERRUN = 3           # chunks read past the next slice's bound, looking for checkpoints
_STX = bytes([STX])
_LATE_NS = int(REORDER_S * 1e9)  # the latest a piece may arrive after its message's log time,
#                                  and a message after a later one in the file (replay's window)


@dataclass(frozen=True)
class SlicePlan:
    path: str
    offsets: tuple        # file offset of each chunk, in file order
    lengths: tuple        # bytes of each chunk record
    starts: tuple         # earliest message log time of each chunk (ns)
    ends: tuple           # latest message log time of each chunk (ns)
    cuts: tuple           # the chunk each slice starts at; cuts[0] == 0
    channels: dict        # the summary's channels, by id
    meta: dict            # the capture's metadata (all of it comes before the first chunk)
    t0_ns: int            # the first piece, in file order
    messages: int         # every message in the file (the summary's statistics)

    @property
    def slices(self) -> int:
        return len(self.cuts)

    def slice_bytes(self, k) -> int:
        return sum(self.lengths[self.cuts[k]:self._end(k)])

    def _end(self, k):
        return self.cuts[k + 1] if k + 1 < len(self.cuts) else len(self.offsets)

    def bound(self, chunk) -> int | None:
        """After this time, every piece of the chunks before `chunk` is past: a task that starts
        at `chunk` has all the pieces after it."""
        return max(self.ends[:chunk]) + _LATE_NS if chunk else None


def plan_slices(path, slice_bytes=SLICE_BYTES, cuts=None) -> SlicePlan | None:
    """How to cut `path` into slices of about `slice_bytes` (or at the chunks `cuts` name);
    None where it cannot be cut (then it is replayed whole)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except (OSError, *READ_ERRORS):
        return None
    if summary is None or summary.statistics is None or len(summary.chunk_indexes) < 2:
        return None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    if any(m.offset > chunks[0].chunk_start_offset for m in summary.metadata_indexes):
        return None  # a link made before it would not know it
    meta, t0 = _head(path)
    if t0 is None:
        return None
    if cuts is None:
        cuts, size = [0], 0
        for i, c in enumerate(chunks):
            if size >= slice_bytes:
                cuts.append(i)
                size = 0
            size += c.chunk_length
    cuts = tuple(sorted({0, *(c for c in cuts if 0 <= c < len(chunks))}))
    if len(cuts) < 2:
        return None
    return SlicePlan(str(path), tuple(c.chunk_start_offset for c in chunks),
                     tuple(c.chunk_length for c in chunks),
                     tuple(c.message_start_time for c in chunks),
                     tuple(c.message_end_time for c in chunks), cuts,
                     dict(summary.channels), meta, t0, summary.statistics.message_count)


def _head(path):
    """The metadata and the first piece's time, read as replay_file reads them."""
    meta = {}
    try:
        for item in read_capture(path):
            if isinstance(item, Meta):
                meta.update(item.values)
            elif isinstance(item, Pieces) and item.pieces:
                return meta, item.pieces[0][0]
            elif isinstance(item, Stopped):
                break
    except CaptureError:
        pass
    return meta, None


# -- one slice, on a worker --------------------------------------------------------------

@dataclass
class Snapshot:
    """What a link had produced before a checkpoint."""
    violations: int
    commands: Counter
    latencies: int
    at: int = 0       # pieces this task had fed the link: orders a task's own checkpoints


ZERO = Snapshot(0, Counter(), 0, 0)


@dataclass
class LinkPart:
    violations: list
    commands: Counter
    latencies: list
    entry: list = field(default_factory=list)   # [(checkpoint, Snapshot)] after the entry bound
    exit: list = field(default_factory=list)    # [(checkpoint, Snapshot)] after the exit bound
    end_violations: list = field(default_factory=list)  # what end() adds, were this the end
    end_needs_time: bool = False   # end() reports held bytes at the time it is given
    last_t: int = 0                # its last piece this task fed (or dropped, when done)
    skipped: int = 0               # pieces dropped before its first request (the head start)


@dataclass
class SliceResult:
    index: int
    links: dict                    # name -> LinkPart, in the order the links were made
    messages: int = 0              # Pieces messages in the slice's own chunks
    all_messages: int = 0          # every message in them (checked against the statistics)
    bytes: int = 0
    newest: int = 0
    problem: str | None = None     # why this slice cannot be stitched


class _Link:
    """One link's replay inside a slice task, with its checkpoint windows: after the entry
    bound (where this task's view becomes whole) and after the exit bound (where the next
    task's does)."""

    def __init__(self, replay, entry_bound, exit_bound):
        self.r = replay
        self.entry_bound, self.exit_bound = entry_bound, exit_bound
        self.entry, self.exit = [], []
        self.looked = self.exit_looked = 0
        self.last_t = None
        self.done = False   # its exit checkpoints noted: the rest is the next task's
        # A task that starts inside the capture starts each link at a request: an answer's tail
        # or a binary NUM read as a frame start would hold the decoder out of step for long.
        # (Only a head start: what is kept is decided by the checkpoints, whatever was dropped.)
        self.waiting_for_request = entry_bound is not None
        self.skipped = 0
        self.fed = 0
        self.serial = isinstance(replay, SerialReplay)

    def _snap(self):
        r = self.r
        return Snapshot(len(r.ctx.violations), Counter(r.commands),
                        len(r.latencies) if r.latencies is not None else 0, self.fed)

    def _wants_entry(self, t):
        return (self.entry_bound is not None and t > self.entry_bound
                and len(self.entry) < CHECKPOINTS and self.looked < SEARCH_PIECES)

    def _wants_exit(self, t):
        return self.exit_bound is not None and t > self.exit_bound

    def _windowed(self, t):
        return self._wants_entry(t) or self._wants_exit(t)

    def feed(self, items):
        """items: this link's pieces in time order, none earlier than those fed before."""
        self.last_t = items[-1][0]
        i, n = 0, len(items)
        if self.waiting_for_request:
            while i < n and (items[i][1] or self.serial and items[i][2][:1] != _STX):
                i += 1
            self.waiting_for_request = i == n
            self.skipped += i
        while i < n and not self.done:
            if self._windowed(items[i][0]):
                self._one(items, i)  # piece by piece: a checkpoint may sit before any of them
                i += 1
                continue
            j = i + 1
            while j < n and not self._windowed(items[j][0]):
                j += 1
            self.r.feed_batch(items[i:j])  # no window here: the replay's own fast loop
            self.fed += j - i
            i = j

    def _one(self, items, i):
        piece = items[i]
        t = piece[0]
        entry, exit_ = self._wants_entry(t), self._wants_exit(t)
        key = self.r.idle_key()
        if key is not None:
            # Identical pieces at one time (a clock stepped back) with the same context would
            # be one checkpoint: its place among the pieces of its time tells them apart. Every
            # piece of a time comes in one feed() (process() holds back the time at its limit),
            # and past the bound both tasks have all of them.
            point = (piece, i - bisect_left(items, t, key=_time), key)
            if entry:
                self.entry.append((point, self._snap()))
            if exit_:
                self.exit.append((point, self._snap()))
        self.looked += entry
        if exit_:
            self.exit_looked += 1
            if len(self.exit) >= CHECKPOINTS or self.exit_looked >= SEARCH_PIECES:
                self.done = True
                return
        self.r.feed_batch([piece])
        self.fed += 1


def replay_slice(plan: SlicePlan, k: int, profile, revision=None, timing=False) -> SliceResult:
    """Slice k of `plan`, from a fresh state; reads on past its chunks for exit checkpoints."""
    n_chunks = len(plan.offsets)
    own_end = plan._end(k)
    last = k + 1 == plan.slices
    entry_bound = plan.bound(plan.cuts[k]) if k else None
    exit_bound = None if last else plan.bound(own_end)
    later_start = [float("inf")] * (n_chunks + 1)  # earliest log time in chunk c or after it
    for c in range(n_chunks - 1, -1, -1):
        later_start[c] = min(plan.starts[c], later_start[c + 1])
    res = SliceResult(k, {})
    make = LinkMaker(plan.path, profile, revision, not timing, timing, dict(plan.meta),
                     [plan.t0_ns / 1e9])
    links: dict[str, _Link] = {}
    held: dict[str, list] = {}
    newest_log = {}  # per link: replay_file holds a link's pieces by its own messages' times

    def process(limit):
        # every piece still to come is at `limit` or later: what is before it is whole
        for name, items in held.items():
            if not items:
                continue
            items.sort()
            cut = bisect_left(items, limit, key=_time)
            if cut:
                link = links.get(name)
                if link is None:
                    link = links[name] = _Link(make(name), entry_bound, exit_bound)
                link.feed(items[:cut])
                held[name] = items[cut:]

    chunk = plan.cuts[k]
    limit = float("-inf")
    past_bound = 0   # chunks read past the exit bound, looking for checkpoints
    for item in read_chunks(plan.path, [(c, plan.offsets[c]) for c in range(chunk, n_chunks)],
                            plan.channels):
        if isinstance(item, Pieces):
            own = chunk < own_end
            res.messages += own
            seen = newest_log.get(item.link)
            if seen is not None and item.log_time <= seen - _LATE_NS:
                res.problem = (f"a message of {item.link} {REORDER_S} s or more older than one "
                               f"before it in the file")
                return res
            newest_log[item.link] = item.log_time if seen is None else max(seen, item.log_time)
            if not item.pieces:
                continue
            if max(map(_first, item.pieces)) - item.log_time > _LATE_NS:  # any piece: the layout
                res.problem = f"a message whose pieces span more than {REORDER_S} s"  # does not
                return res                                          # promise their order
            if own:
                res.bytes += item.nbytes
            res.newest = max(res.newest, item.pieces[-1][0])
            held.setdefault(item.link, []).extend(item.pieces)
        elif isinstance(item, ChunkEnd):
            if item.index < own_end:
                res.all_messages += item.messages
                gap = _gap_problem(plan, item.index)
                if gap:
                    res.problem = gap
                    return res
            chunk = item.index + 1
            limit = later_start[chunk]
            process(limit)
            if not last and chunk >= own_end and limit > exit_bound:
                past_bound += 1
                # every link's exit checkpoints noted; a link silent since before the bound may
                # go on in a later chunk, so it is read on for (up to MAX_OVERRUN chunks)
                if all(link.done for link in links.values()) or past_bound > MAX_OVERRUN:
                    break
        elif isinstance(item, Stopped):
            res.problem = f"the file breaks at byte {item.offset}: {item.reason}"
            return res
    else:
        if not last and limit <= exit_bound:
            res.problem = "the chunks after the slice end before its own pieces do"
            return res
    for name, link in links.items():
        r = link.r
        part = LinkPart(r.ctx.violations[:], r.commands.copy(),
                        list(r.latencies) if r.latencies is not None else [],
                        link.entry, link.exit, end_needs_time=r.held_bytes(), last_t=link.last_t,
                        skipped=link.skipped)
        seen = len(r.ctx.violations)
        r.end(res.newest / 1e9)   # as if the capture ended here: kept only if it does, for this link
        part.end_violations = r.ctx.violations[seen:]
        res.links[name] = part
    return res


# -- the stitch, on the client ----------------------------------------------------------

class NotStitched(Exception):
    """Why slices of a capture cannot be stitched: replay it whole instead."""


def stitch(plan: SlicePlan, results: list, max_violations=10000, timing=False) -> ReplayReport:
    """The report replay_file gives for plan.path, from the results of all its slices (in
    any order); NotStitched where that cannot be proven."""
    results = sorted(results, key=lambda r: r.index)
    if [r.index for r in results] != list(range(plan.slices)):
        raise NotStitched("a slice's result is missing")
    for r in results:
        if r.problem:
            raise NotStitched(f"slice {r.index}: {r.problem}")
    if sum(r.all_messages for r in results) != plan.messages:
        raise NotStitched("messages outside the chunks the summary indexes")
    newest = max(r.newest for r in results)
    report = ReplayReport(plan.path, meta=dict(plan.meta), latencies=[] if timing else None)
    report.messages = sum(r.messages for r in results)
    report.bytes = sum(r.bytes for r in results)
    names = list(dict.fromkeys(name for r in results for name in r.links))
    for name in names:
        segments = _segments(plan, results, name)
        violations, commands, latencies = [], Counter(), []
        for i, start, stop in segments:
            part = results[i].links[name]
            violations += part.violations[start.violations:stop.violations if stop else None]
            commands += (stop.commands if stop else part.commands) - start.commands
            latencies += part.latencies[start.latencies:stop.latencies if stop else None]
        final = results[segments[-1][0]]
        if final.links[name].end_needs_time and final.newest != newest:
            raise NotStitched(f"{name} ends with bytes held, in a slice before the capture's end")
        violations += final.links[name].end_violations
        report.frames.update(commands)
        report.violations.extend(violations[:max_violations])
        if report.latencies is not None:
            report.latencies.extend((t, name, code, ms) for t, code, ms in latencies)
    report.span_s = newest / 1e9 - plan.t0_ns / 1e9
    report.violations.sort(key=lambda v: (v.t, v.link))
    return report


def _segments(plan, results, name) -> list:
    """[(slice, Snapshot it owns the link from, Snapshot it owns it up to, or None: to its
    end)]: at each cut, the first checkpoint both sides share hands the link on."""
    segments, owner, ended = [], None, None
    for j, res in enumerate(results):
        part = res.links.get(name)
        if owner is None:
            if part is not None:  # no slice before saw it: this one saw it from its start
                if part.skipped:
                    raise NotStitched(f"{name} begins inside slice {j} with bytes before its "
                                      f"first request")
                owner = (j, ZERO)
            continue
        if ended is not None:
            if part is not None and j > ended + 1:
                raise NotStitched(f"{name} is silent for the whole of slice {j - 1}")
            continue
        i, start = owner
        prev = results[i].links[name]
        bound = plan.bound(plan.cuts[j])
        if prev.last_t <= bound and (part is None or part.last_t <= bound):
            ended = i   # its last piece is before the cut: slice i owns it to its end
            continue
        shared = dict(part.entry) if part is not None else {}
        # slice i's replay is the whole file's only from where it took the link over (start):
        # a checkpoint before that (a short slice, its exit bound at its entry bound) hands over
        # a state nobody vouched for, and would make a segment that runs backwards
        stop = next((snap for p, snap in prev.exit if p in shared and snap.at >= start.at), None)
        if stop is None:
            raise NotStitched(f"{name}: no checkpoint shared by slices {i} and {j}")
        point = next(p for p, snap in prev.exit if snap is stop)
        segments.append((i, start, stop))
        owner = (j, shared[point])
    segments.append((owner[0], owner[1], None))
    return segments


def _gap_problem(plan, c) -> str | None:
    """What the whole-file reader would stop at, or take, in the records after chunk c (its
    message indexes; after the last chunk, the summary and footer too), which a slice task
    otherwise never reads: it seeks from chunk to chunk."""
    start = plan.offsets[c] + plan.lengths[c]
    stop = plan.offsets[c + 1] if c + 1 < len(plan.offsets) else None
    try:
        with open(plan.path, "rb") as f:
            f.seek(start)
            if stop is not None and start >= stop:
                return None if start == stop else f"chunk {c} runs into the next one"
            for rec in StreamReader(f, skip_magic=True, record_size_limit=64 * 1024 * 1024,
                                    validate_crcs=True, emit_chunks=True).records:
                if isinstance(rec, (Chunk, Message, Metadata)):
                    return f"a {type(rec).__name__} record after chunk {c}, outside the index"
                if stop is not None and f.tell() >= stop:
                    return None if f.tell() == stop else f"a record after chunk {c} runs into the next"
    except (OSError, *READ_ERRORS) as exc:
        return f"the file breaks after chunk {c}: {exc}"
    return None if stop is None else f"the file ends after chunk {c}"


_first = itemgetter(0)


def _time(item):
    return item[0]
