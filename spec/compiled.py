"""Decoders and encoders generated from the grammar: Python source specialised to each command's
declaration, compiled once per SerialGrammar (revision and profile), as construct's compile()
and msgspec do it.

Why: interpreting the declarations frame by frame (walk the field list, look ranges up in the
profile, build a frozen dataclass) costs ~9 us a frame, and traffic whose frames all differ
(speeds, odometry, sensor words) gets no help from a cache. A generated function knows its
command's offsets, field types, ranges, profile tables and cross-field rules as constants.

Strictness is kept by construction: a generated decoder returns a Decoded only for a frame it
found wholly valid (ETX, LRC, FLAG, field syntax, ranges, constraints, word count); at the first
thing that is wrong it returns None and the interpretive path (SerialGrammar._decode) decodes
the frame again and writes the structured errors. So every error is made in one place, and
tests/test_grammar_properties.py checks the two paths give equal verdicts on valid and on
malformed frames. Encoders likewise hand anything unusual (a value of another type, out of what
the wire can carry) to the interpretive builder, which raises its own errors.

Nothing here is written per command: `_DECODE` / `_ENCODE` hold one source template per field
*type* of spec/fields.py; a field type without one is called through its own decode_bytes.
`GeneratedGrammar.source` is the generated module, for reading.
"""
from __future__ import annotations

import struct

from .command import AsciiReply, BinaryReply, BVReply, FlagReply
from .fields import Dec, Digit, Nibble, Padded2, RawByte, SignMag16, SignMag32, Text10, Word
from .framing import BV_REPLY_LEN, BV_REQUEST_LEN, FLAG_VALUES, lrc

# --- per field type: decode `c` (the field's bytes) or `p[k]` into `v`, or `return None` ------
# {c}: an expression for the field's bytes, {b}: for its first byte, {b2}: its second byte.
_DECODE = {
    Dec: ["if {c}.isdigit() or ({c}[:1] == b'-' and {c}[1:].isdigit()):", "    {v} = int({c})",
          "else:", "    return None"],
    Digit: ["{v} = {b} - 48", "if not 0 <= {v} <= 9:", "    return None"],
    Padded2: ["if not {c}.isdigit():", "    return None", "{v} = int({c})"],
    SignMag16: ["{v} = ({b} << 8) | {b2}", "if {v} & 0x8000:", "    {v} = -({v} & 0x7FFF)"],
    SignMag32: ["{v} = int.from_bytes({c}, 'big')", "if {v} & 0x80000000:",
                "    {v} = -({v} & 0x7FFFFFFF)"],
    Word: ["{v} = ({b} << 8) | {b2}"],
    RawByte: ["{v} = {b}"],
    Nibble: ["{v} = {b} - 48", "if not 0 <= {v} <= 15:", "    return None"],
}
# Field types whose bytes, once the generated code accepts them, are printable text only
_TEXT_FIELDS = (Dec, Digit, Padded2, Nibble, Text10)
_CALL_DECODE = ["try:", "    {v} = {F}.decode_bytes({c})", "except (ValidationError, ValueError):",
                "    return None"]

# --- per field type: encode `{v}` into bytes `{o}`, or `return None` (the builder decides) -----
_ENCODE = {
    Dec: ["if {v}.__class__ is not int:", "    return None", "{o} = b'%d' % {v}"],
    Digit: ["if {v}.__class__ is not int or not 0 <= {v} <= 9:", "    return None",
            "{o} = b'%d' % {v}"],
    Padded2: ["if {v}.__class__ is not int or not 0 <= {v} <= 99:", "    return None",
              "{o} = b'%02d' % {v}"],
    SignMag16: ["if {v}.__class__ is not int or not -32767 <= {v} <= 32767:", "    return None",
                "{o} = ((-{v}) | 0x8000 if {v} < 0 else {v}).to_bytes(2, 'big')"],
    SignMag32: ["if {v}.__class__ is not int or not -2147483647 <= {v} <= 2147483647:",
                "    return None",
                "{o} = ((-{v}) | 0x80000000 if {v} < 0 else {v}).to_bytes(4, 'big')"],
    Word: ["if {v}.__class__ is not int or not 0 <= {v} <= 65535:", "    return None",
           "{o} = {v}.to_bytes(2, 'big')"],
    RawByte: ["if {v}.__class__ is not int or not 0 <= {v} <= 255:", "    return None",
              "{o} = bytes(({v},))"],
    Nibble: ["if {v}.__class__ is not int or not 0 <= {v} <= 15:", "    return None",
             "{o} = bytes((48 + {v},))"],
}


def _text10_decode(f):
    """The common shape of a Text10 (spaces, then digits, a point and exactly `decimals`
    digits) read inline; anything else goes through the field's own decode_bytes, which decides."""
    if f.decimals:
        fast = ["s = {c}.strip(b' ')", "w, dot, fr = s.partition(b'.')",
                "if dot and len(fr) == %d and fr.isdigit() and (w.isdigit() or (w[:1] == b'-' "
                "and w[1:].isdigit())):" % f.decimals, "    {v} = float(s)"]
    else:
        fast = ["s = {c}.strip(b' ')", "if s.isdigit():", "    {v} = int(s)"]
    return fast + ["else:"] + ["    " + line for line in _CALL_DECODE]


def _text10_encode(f):
    if f.decimals:
        return ["if {v}.__class__ is not float and {v}.__class__ is not int:", "    return None",
                "{o} = (b'%%.%df' %% {v})" % f.decimals,
                "if len({o}) > 10:", "    return None", "{o} = {o}.rjust(10)"]
    return ["if {v}.__class__ is not int:", "    return None", "{o} = b'%d' % {v}",
            "if len({o}) > 10:", "    return None", "{o} = {o}.rjust(10)"]


class _Source:
    """Lines of the generated module and the constants its functions read."""

    def __init__(self):
        self.lines: list[str] = []
        self.ns: dict = {}
        self._n = 0

    def const(self, value, stem="K") -> str:
        self._n += 1
        name = f"_{stem}{self._n}"
        self.ns[name] = value
        return name

    def emit(self, indent: int, lines):
        pad = "    " * indent
        self.lines.extend(pad + line for line in lines)


def _fill(template, **kw):
    return [line.format(**kw) for line in template]


def _payload(src: _Source, grammar, cmd, payload, indent: int, var="p", build=True):
    """Lines that parse bytes `var` as `payload` into v0, v1 ... (or return None), check the
    ranges and constraints, and leave `vals` (tuple) and `flds` (dict; with build=False only
    where a constraint reads it)."""
    fields = payload.fields
    names = [f"v{i}" for i in range(len(fields))]
    lines: list[str] = []
    if fields and all(type(f) is Dec for f in fields):
        # ';' between every value: one split does what a find per field would
        # and with only digits, '-' and ';' present, int() accepts exactly what parse_decimal
        # does (an optional '-', then digits): no '+', space or '_' can reach it
        parts = "".join(f"c{i}, " for i in range(len(fields)))
        lines += [f"if {var}.translate(None, b'0123456789;-'):", "    return None",
                  f"parts = {var}.split(b';')", f"if len(parts) != {len(fields)}:", "    return None",
                  f"{parts}= parts", "try:"]
        lines += [f"    {names[i]} = int(c{i})" for i in range(len(fields))]
        lines += ["except ValueError:", "    return None"]
    else:
        fixed, pos = True, 0        # while every field so far has a width, offsets are constants
        if payload.fixed_len is not None:
            lines += [f"if len({var}) != {payload.fixed_len}:", "    return None"]
        else:
            lines += [f"n = len({var})"]
        last = len(fields) - 1
        for i, f in enumerate(fields):
            at = str(pos) if fixed else "pos"
            w = f.width
            if w is not None:
                end = str(pos + w) if fixed else f"pos + {w}"
                if payload.fixed_len is None:
                    lines += [f"if {end} > n:", "    return None"]
                chunk = f"{var}[{at}:{end}]"
                nxt = None
            elif i == last:
                end, chunk, nxt = "n", f"{var}[{at}:]", "n"
            else:
                lines += [f"e = {var}.find(b';', {at})", "if e < 0:", "    return None"]
                end, chunk, nxt = "e", f"{var}[{at}:e]", "e + 1"
            tpl = _DECODE.get(type(f))
            if type(f) is Text10:
                lines += [f"c = {chunk}"] + _fill(_text10_decode(f), v=names[i], c="c",
                                                  F=src.const(f, "F"))
            elif tpl is None:
                lines += _fill(_CALL_DECODE, v=names[i], c=chunk, F=src.const(f, "F"))
            else:
                b = f"{var}[{at}]" if fixed else f"{var}[pos]"
                b2 = f"{var}[{pos + 1}]" if fixed else f"{var}[pos + 1]"
                if "{c}" in "".join(tpl):
                    lines += [f"c = {chunk}"]
                lines += _fill(tpl, c="c", v=names[i], b=b, b2=b2)
            if w is not None and fixed:
                pos += w
            else:
                fixed = False
                lines += [f"pos = {nxt if nxt else end}"]
        if payload.fixed_len is None:
            lines += [f"if {'pos' if not fixed else pos} != n:", "    return None"]
    # ranges, as SerialGrammar.range_errors reads them (declaration or profile table)
    index = {f.name: i for i, f in enumerate(fields)}
    for i, f in enumerate(fields):
        v = names[i]
        if f.table:
            table = grammar.profile.table(cmd.board, f.table)
            if f.key is None:
                lines += [f"if {v} not in {src.const(frozenset(table), 'T')}:", "    return None"]
            elif f.key in index:
                t = src.const({k: (p.min, p.max) for k, p in table.items()}, "T")
                lines += [f"r = {t}.get({names[index[f.key]]})",
                          f"if r is not None and not r[0] <= {v} <= r[1]:", "    return None"]
            else:
                return None  # a key outside this payload: leave the command to the interpreter
        elif f.lo is not None:
            lines += [f"if not {f.lo!r} <= {v} <= {f.hi!r}:", "    return None"]
    tup = "(" + "".join(f"{v}, " for v in names) + ")"
    constraints = getattr(cmd, "constraints", ()) if payload is cmd.request else ()
    if build:
        lines += [f"vals = {tup}"]
    if build or constraints:
        lines += ["flds = {" + ", ".join(f"{f.name!r}: {names[i]}" for i, f in enumerate(fields)) + "}"]
    for _, ok in constraints:
        lines += [f"if not {src.const(ok, 'C')}(flds):", "    return None"]
    src.emit(indent, lines)
    return True


def _new_decoded(src: _Source, **given) -> str:
    """An expression making a Decoded without its Python-level constructor: every field in
    order, those not given at their declared defaults."""
    from .grammar import Decoded
    items = []
    for name in Decoded._fields:
        if name in given:
            items.append(given[name])
        else:
            items.append(src.const(Decoded._field_defaults[name], "D"))
    return "_tnew(_Decoded, (" + ", ".join(items) + ",))"


class GeneratedGrammar:
    """The generated functions of one SerialGrammar: `decode(raw, board, answer_to)` with the
    same signature and results as SerialGrammar._decode, `encode_request`, `encode_reply`."""

    def __init__(self, grammar):
        from .grammar import Decoded
        self.grammar = grammar
        src = _Source()
        src.ns.update(_tnew=tuple.__new__, _Decoded=Decoded, _lrc=lrc,
                      _generic=grammar._decode, _FLAGS=FLAG_VALUES, _unpack=struct.unpack,
                      ValidationError=_validation_error())
        boards = (None, *grammar.commands)
        requests = {b: {} for b in boards}   # board -> code bytes -> function name
        checks = {b: {} for b in boards}     # the same, of the check-only functions
        # board -> code bytes -> the declaration each check-only function was made from
        self.request_checks: dict = {b: {} for b in boards}
        answer_checks = {b: {} for b in grammar.commands}
        replies = {b: {} for b in boards}    # board -> code -> function name
        self._encoders: dict = {}            # (board, code, q|r) -> function name
        for board, table in grammar.commands.items():
            for code, cmd in table.items():
                rq, rp = self._request_fn(src, cmd), self._reply_fn(src, cmd)
                ck = self._request_fn(src, cmd, check=True)
                cp = self._reply_fn(src, cmd, check=True)
                if cp:
                    answer_checks[board][code] = cp
                self._encode_fns(src, cmd)
                for b in (board, None) if grammar._by_code.get(code) is cmd else (board,):
                    if rq:
                        requests[b][code.encode()] = rq
                    if ck:
                        checks[b][code.encode()] = ck
                        self.request_checks[b][code.encode()] = cmd
                    if rp:
                        replies[b][code] = rp
        src.ns["_RQ"] = {b: {} for b in boards}
        src.ns["_RP"] = {b: {} for b in boards}
        src.ns["_CK"] = {b: {} for b in boards}
        src.ns["_CP"] = {b: {} for b in grammar.commands}
        self._dispatch(src)
        self.source = "\n".join(src.lines) + "\n"
        self.ns = src.ns
        self._lazy = _LazyFunctions(self, src.lines, f"<generated decoder: {grammar.revision}>")
        for b in boards:  # the dispatch tables, now that the functions exist
            src.ns["_RQ"][b].update(_by_two_bytes({k: src.ns[v] for k, v in requests[b].items()}))
            src.ns["_RP"][b].update({k: src.ns[v] for k, v in replies[b].items()})
        for b in boards:
            src.ns["_CK"][b].update(_by_two_bytes({k: src.ns[v] for k, v in checks[b].items()}))
        for b in grammar.commands:
            src.ns["_CP"][b].update({k: src.ns[v] for k, v in answer_checks[b].items()})
        self.decode = src.ns["decode"]
        self.generated = src.ns["generated"]  # a verdict only for a wholly valid frame, else None
        # clean_request(raw, board): the command's code exactly where generated(raw, board)
        # reads raw as a request (first byte after STX >= 0x41) without building its Decoded
        self.clean_request = src.ns["clean_request"]
        # clean_answer(raw, board, answer_to): raw is answer_to's success answer, wholly valid
        # (generated(raw, board, answer_to) is not None and of the success shape), without
        # building the Decoded
        self.clean_answer = src.ns["clean_answer"]
        # (board, code) of the requests whose every byte between code and ETX clean_request
        # has proved printable (digits, sign, point, space, ';', 0x30-0x3F): such a frame holds
        # no STX or ETX, so a stream decoder cuts it whole by its first ETX
        self.text_only_requests = frozenset(
            (board, code) for board, table in grammar.commands.items()
            for code, cmd in table.items()
            if not cmd.binary_request and not code.startswith("BV") and code.isalnum()
            and all(type(f) in _TEXT_FIELDS for f in cmd.request.fields))
        self._req_enc = {}
        self._rep_enc = {}
        for (board, code, kind), name in self._encoders.items():
            cmd = grammar.commands[board][code]
            if kind == "q":
                self._req_enc[(board, code)] = src.ns[name]
                if grammar._by_code.get(code) is cmd:
                    self._req_enc[(None, code)] = src.ns[name]
            else:
                self._rep_enc[id(cmd)] = (cmd, src.ns[name])

    # --- decode -------------------------------------------------------------------------------

    @staticmethod
    def _name(kind, cmd):
        return f"_{kind}_{cmd.board}_{''.join(ch if ch.isalnum() else '_' for ch in cmd.code)}_" \
               f"{'u' if cmd.code[-1:].isupper() else 'l'}"

    def _request_fn(self, src, cmd, check=False):
        """def f(raw, n): raw is STX code payload ETX LRC with ETX and LRC already checked.
        check=True: the same tests, returning the command's code instead of a Decoded."""
        name = self._name("ck" if check else "rq", cmd)
        start = len(src.lines)
        code_len = len(cmd.code)
        src.emit(0, [f"def {name}(raw, n):"])
        if cmd.binary_request:
            src.emit(1, [f"if n != {BV_REQUEST_LEN}:", "    return None"])
        if not cmd.request.fields:  # a poll: nothing to parse
            src.emit(1, [f"if n != {code_len + 3}:", "    return None"])
            src.emit(1, [f"return {cmd.code!r}" if check else f"return {_new_decoded(src, raw='raw', kind=repr('request'), command=repr(cmd.code), board=repr(cmd.board), flag='None', values='()', fields='{}', lrc_ok='True', errors='()', payload=repr(b''), syntax_ok='True')}"])
            return name
        src.emit(1, [f"p = raw[{1 + code_len}:-2]"])
        if _payload(src, self.grammar, cmd, cmd.request, 1, build=not check) is None:
            del src.lines[start:]
            return None
        src.emit(1, [f"return {cmd.code!r}" if check else f"return {_new_decoded(src, raw='raw', kind=repr('request'), command=repr(cmd.code), board=repr(cmd.board), flag='None', values='vals', fields='flds', lrc_ok='True', errors='()', payload='p', syntax_ok='True')}"])
        return name

    def _reply_fn(self, src, cmd, check=False):
        """def f(raw, n, flag): an ASCII (FLAG) reply with ETX, LRC and FLAG checked; or, for a
        binary reply, raw with NUM, ETX, LRC and the whole number of words checked.
        check=True: True only for the command's success answer (its OK FLAG and payload, a
        binary answer to a binary command: what spec.exchange calls success), wholly valid;
        which other FLAGs an exchange may get is the judge's to say (captures/fast_exchange)."""
        name = self._name("cp" if check else "rp", cmd)
        start = len(src.lines)
        reply = cmd.reply
        new = (lambda *_: "True") if check else lambda kind, flag, values, fields, payload: _new_decoded(  # noqa: E731
            src, raw="raw", kind=repr(kind), command=repr(cmd.code), board=repr(cmd.board),
            flag=flag, values=values, fields=fields, lrc_ok="True", errors="()", payload=payload,
            syntax_ok="True")
        src.emit(0, [f"def {name}(raw, n, flag):"])
        if isinstance(reply, BinaryReply):
            want = self.grammar.word_count(cmd)
            multi = len(reply.words) > 1
            src.emit(1, ["if flag is not None:",  # an ASCII frame (a FLAG) answering a binary command
                         "    return None" if check else "    if flag == 0x30 or n != 4:",
                         *([] if check else ["        return None",
                                             f"    return {new('ascii', 'flag', '()', '{}', 'raw[2:-2]')}"]),
                         f"if n != {2 * want + 5}:", "    return None",
                         "data = raw[3:-2]", f"w = _unpack('>{want}H', data)"])
            checks, items = [], []
            for i in range(want):
                f = reply.word(i) if multi else reply.words[0]
                if f is None:
                    continue
                label = f.name if multi else f"{f.name}_{i}"
                items.append(f"{label!r}: w[{i}]")
                if f.lo is not None:
                    checks.append(f"not {f.lo!r} <= w[{i}] <= {f.hi!r}")
            if checks:
                src.emit(1, [f"if {' or '.join(checks)}:", "    return None"])
            src.emit(1, [f"return {new('binary', 'None', 'w', '{' + ', '.join(items) + '}', 'data')}"])
        else:
            src.emit(1, ["if flag is None:", "    return None"])  # binary frame: a wrong shape
            if isinstance(reply, AsciiReply):
                src.emit(1, [f"if flag != {reply.ok}:",
                             "    return None" if check else
                             f"    return {new('ascii', 'flag', '()', '{}', 'raw[2:-2]')}",
                             "p = raw[2:-2]"])
                if _payload(src, self.grammar, cmd, reply.payload, 1, build=not check) is None:
                    del src.lines[start:]
                    return None
                src.emit(1, [f"return {new('ascii', 'flag', 'vals', 'flds', 'p')}"])
            elif check:  # success: the OK FLAG of a FlagReply; BV's is its 16 bytes (_bv)
                ok = reply.ok if isinstance(reply, FlagReply) else None
                src.emit(1, [f"if n != 4 or flag != {ok}:", "    return None", "return True"])
            else:  # a bare FLAG (FlagReply, or BV's E-stop answer)
                src.emit(1, ["if n != 4:", "    return None",
                             f"return {new('ascii', 'flag', '()', '{}', 'raw[2:-2]')}"])
        return name

    def _bv_reply(self, src):
        cmd = self.grammar.commands.get("drive", {}).get("BV")
        if cmd is None or not isinstance(cmd.reply, BVReply):
            src.emit(0, ["def _bv(raw):", "    return None"])
            return
        src.emit(0, ["def _bv(raw):",
                     f"    if raw[14] != 3 or _xor(raw, 1, 15) != raw[15]:", "        return None"])
        pos, names = 2, []
        for i, f in enumerate(cmd.reply.fields):
            tpl = _DECODE.get(type(f))
            chunk = f"raw[{pos}:{pos + f.width}]"
            v = f"v{i}"
            if tpl is None or any("return None" in line for line in tpl):
                # the interpreter decodes BV fields without checking them: so do we
                src.emit(1, [f"{v} = {src.const(f, 'F')}.decode_bytes({chunk})"])
            else:
                src.emit(1, _fill(tpl, c=chunk, v=v, b=f"raw[{pos}]", b2=f"raw[{pos + 1}]"))
            names.append(v)
            pos += f.width
        tup = "(" + "".join(f"{v}, " for v in names) + ")"
        flds = "{" + ", ".join(f"{f.name!r}: v{i}" for i, f in enumerate(cmd.reply.fields)) + "}"
        src.emit(1, [f"return {_new_decoded(src, raw='raw', kind=repr('bv'), command=repr('BV'), board=repr('drive'), flag='raw[1]', values=tup, fields=flds, lrc_ok='True', errors='()', payload='raw[2:14]', syntax_ok='True')}"])

    def _dispatch(self, src):
        self._bv_reply(src)
        plain = dict(raw="raw", command="None", board="board", lrc_ok="True", errors="()",
                     syntax_ok="True")
        new_ascii = _new_decoded(src, kind="'ascii'", flag="b1", values="()", fields="{}",
                                 payload="raw[2:-2]", **plain)
        new_binary = _new_decoded(src, kind="'binary'", flag="None", fields="{}",
                                  values="_unpack('>%dH' % ((n - 5) // 2), raw[3:-2])",
                                  payload="raw[3:-2]", **plain)
        src.emit(0, [
            "def _xor(raw, start, stop):",
            "    if stop - start > 48:",  # long binary answers: fold as one int (framing.lrc)
            "        return _lrc(raw[start:stop])",
            "    x = 0",
            "    for b in raw[start:stop]:",
            "        x ^= b",
            "    return x",
        ])
        dispatch = [
            "def {name}(raw, board=None, answer_to=None):",
            "    n = len(raw)",
            "    if n < 4 or raw[0] != 2:",
            "        {fallback}",
            "    b1 = raw[1]",
            "    d = None",
            "    if b1 >= 0x41:",
            "        t = _RQ.get(board)",
            "        if t is not None and raw[n - 2] == 3:",
            # the LRC is the XOR of raw[1:n-1]: with STX (2) first, the whole frame XORs to 2
            # exactly when it matches (one loop, no slice: the hottest line of a replay)
            "            if n < 48:",
            "                x = 0",
            "                for b in raw:",
            "                    x ^= b",
            "            else:",
            "                x = _lrc(raw)",
            "            if x == 2:",
            "                f = t.get(raw[1:3])",
            "                if f.__class__ is tuple:  # a 3-character code starts so",
            "                    f = f[0].get(raw[1:4], f[1])",
            "                if f is not None:",
            "                    d = f(raw, n)",
            "    elif b1 >= 0x30:",
            "        if b1 <= 0x3F and raw[n - 2] == 3:",
            f"            if answer_to == 'BV' and n == {BV_REPLY_LEN} and b1 == 0x30:",
            "                d = _bv(raw)",
            "            elif b1 in _FLAGS and _xor(raw, 1, n - 1) == raw[n - 1]:",
            "                if answer_to is None:",
            f"                    d = {new_ascii}",
            "                else:",
            "                    t = _RP.get(board)",
            "                    f = t.get(answer_to) if t is not None else None",
            "                    if f is not None:",
            "                        d = f(raw, n, b1)",
            "    elif n >= 5 and ((b1 << 8) | raw[2]) == n - 5 and n & 1 and raw[n - 2] == 3 \\",
            "            and _xor(raw, 3, n - 2) == raw[n - 1]:",
            "        if answer_to is None:",
            f"            d = {new_binary}",
            "        else:",
            "            t = _RP.get(board)",
            "            f = t.get(answer_to) if t is not None else None",
            "            if f is not None:",
            "                d = f(raw, n, None)",
            "    if d is None:",
            "        {fallback}",
            "    return d",
        ]
        # `decode` hands what it does not return to the interpreter; `generated` returns None
        # there instead (the property tests compare the generated verdicts with construct)
        src.emit(0, [
            "def clean_request(raw, board):",
            "    n = len(raw)",
            "    if n < 4 or raw[0] != 2 or raw[1] < 0x41 or raw[n - 2] != 3:",
            "        return None",
            "    t = _CK.get(board)",
            "    if t is None:",
            "        return None",
            "    if n < 48:",  # STX ^ the LRC's bytes ^ LRC is STX when the LRC is right
            "        x = 0",
            "        for b in raw:",
            "            x ^= b",
            "        if x != 2:",
            "            return None",
            "    elif _lrc(raw[1:n - 1]) != raw[n - 1]:",
            "        return None",
            "    f = t.get(raw[1:3])",
            "    if f.__class__ is tuple:",
            "        f = f[0].get(raw[1:4], f[1])",
            "    return None if f is None else f(raw, n)",
        ])
        src.emit(0, [
            "def clean_answer(raw, board, answer_to):",
            "    n = len(raw)",
            "    if n < 4 or raw[0] != 2:",
            "        return False",
            "    b1 = raw[1]",
            "    if b1 >= 0x41:",
            "        return False",
            "    t = _CP.get(board)",
            "    f = t.get(answer_to) if t is not None else None",
            "    if b1 >= 0x30:",
            "        if b1 <= 0x3F and raw[n - 2] == 3:",
            f"            if answer_to == 'BV' and n == {BV_REPLY_LEN} and b1 == 0x30:",
            "                return _bv(raw) is not None",
            "            if b1 in _FLAGS and _xor(raw, 1, n - 1) == raw[n - 1] and f is not None:",
            "                return f(raw, n, b1) is not None",
            "        return False",
            "    if n >= 5 and ((b1 << 8) | raw[2]) == n - 5 and n & 1 and raw[n - 2] == 3 \\",
            "            and _xor(raw, 3, n - 2) == raw[n - 1] and f is not None:",
            "        return f(raw, n, None) is not None",
            "    return False",
        ])
        for name, fallback in (("decode", "return _generic(raw, board, answer_to)"),
                               ("generated", "return None")):
            src.emit(0, [""] + [line.replace("{name}", name).replace("{fallback}", fallback)
                                for line in dispatch])

    # --- encode -------------------------------------------------------------------------------

    def _encode_fns(self, src, cmd):
        """def eq(values) -> request frame bytes or None; def er(values) -> the OK reply."""
        self._payload_encoder(src, cmd, cmd.request, "q",
                              lambda body: [f"b = {cmd.code.encode()!r} + {body}",
                                            "return b'\\x02' + b + bytes((3, _xor(b, 0, len(b)) ^ 3))"])
        reply = cmd.reply
        if isinstance(reply, AsciiReply):
            self._payload_encoder(src, cmd, reply.payload, "r",
                                  lambda body: [f"b = {body}",
                                                f"return bytes((2, {reply.ok})) + b + "
                                                f"bytes((3, _xor(b, 0, len(b)) ^ {reply.ok ^ 3}))"])

    def _payload_encoder(self, src, cmd, payload, kind, frame):
        name = self._name("e" + kind, cmd)
        fields = payload.fields
        lines = [f"def {name}(values):",
                 "    if values.__class__ is not list and values.__class__ is not tuple "
                 f"or len(values) != {len(fields)}:", "        return None"]
        if fields:
            lines.append("    " + "".join(f"v{i}, " for i in range(len(fields))) + "= values")
        pieces = []
        last = len(fields) - 1
        for i, f in enumerate(fields):
            tpl = _text10_encode(f) if type(f) is Text10 else _ENCODE.get(type(f))
            if tpl is None:
                return
            lines += ["    " + line for line in _fill(tpl, v=f"v{i}", o=f"o{i}")]
            pieces.append(f"o{i}")
            if type(f) is Dec and i != last:
                pieces.append("b';'")
        body = " + ".join(pieces) if pieces else "b''"
        lines += ["    " + line for line in frame(body)]
        src.lines.extend(lines)
        self._encoders[(cmd.board, cmd.code, kind)] = name

    def encode_request(self, code, values, board):
        """The request frame, or None: the interpreter builds it (and raises what it raises)."""
        f = self._req_enc.get((board, code))
        return f(values) if f is not None else None

    def encode_reply(self, cmd, values, flag):
        """The OK reply of an ASCII-payload command, or None (every other shape is cheap already)."""
        entry = self._rep_enc.get(id(cmd))
        if entry is None or entry[0] is not cmd or values is None or \
                (flag is not None and flag != cmd.reply.ok):
            return None
        return entry[1](values)


class _LazyFunctions:
    """The generated module, compiled a function at a time when it is first called: a command
    that never comes costs nothing (compiling all of them was most of a command's start).

    The dispatch functions are compiled at once; every other function stands in the tables as a
    stub that compiles it, puts it where the stub stood and calls it. Each is compiled at its
    own line of `source`, so tracebacks and profiles name the lines of the whole module."""

    EAGER = ("decode", "generated", "clean_request", "clean_answer", "_bv", "_xor")

    def __init__(self, owner, lines, filename):
        self.owner, self.ns, self.filename = owner, owner.ns, filename
        self.chunks = {}   # name -> (first line, source)
        start = None
        for i, line in enumerate(lines + ["def _end_():"]):
            if line.startswith("def "):
                if start is not None:
                    self.chunks[name] = (start, "\n".join(lines[start:i]) + "\n")
                start, name = i, line[4:line.index("(")]
        for name in self.EAGER:
            self._compile(name)
        for name in self.chunks:
            if name not in self.ns:
                self.ns[name] = self._stub(name)

    def _stub(self, name):
        def compile_and_call(*args):
            return self.compiled(name)(*args)
        compile_and_call.lazy = name
        return compile_and_call

    def _compile(self, name):
        first, text = self.chunks[name]
        exec(compile("\n" * first + text, self.filename, "exec"), self.ns)

    def compiled(self, name):
        """The function itself, compiled now if it was not; the stub's places get it."""
        fn = self.ns[name]
        if getattr(fn, "lazy", None) is None:
            return fn
        stub = fn
        self._compile(name)
        fn = self.ns[name]
        ns, owner = self.ns, self.owner
        for table in ("_RQ", "_RP", "_CK", "_CP"):
            for by_board in ns[table].values():
                _replace(by_board, stub, fn)
        for key, f in owner._req_enc.items():
            if f is stub:
                owner._req_enc[key] = fn
        for key, (cmd, f) in owner._rep_enc.items():
            if f is stub:
                owner._rep_enc[key] = (cmd, fn)
        return fn


def _replace(table: dict, stub, fn):
    for key, f in table.items():
        if f is stub:
            table[key] = fn
        elif f.__class__ is tuple:   # (3-character codes, the 2-character code's function)
            _replace(f[0], stub, fn)
            if f[1] is stub:
                table[key] = (f[0], fn)


def _by_two_bytes(table: dict) -> dict:
    """code -> function as one lookup of the two bytes after STX; where 3-character codes start
    with them, (their table, the 2-character code's function or None): SerialGrammar.match_code
    tries three characters first."""
    out = {k: f for k, f in table.items() if len(k) == 2}
    for k, f in table.items():
        if len(k) == 3:
            group = out.get(k[:2])
            if group.__class__ is not tuple:
                group = out[k[:2]] = ({}, group)
            group[0][k] = f
    return out


def _validation_error():
    import construct
    return construct.ValidationError


def generate(grammar) -> GeneratedGrammar:
    return GeneratedGrammar(grammar)
