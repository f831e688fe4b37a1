"""DBC frame codecs compiled at start-up: cantools' results at a fraction of its cost.

:class:`FrameCodec` reads one message's layout from its cantools
:class:`~cantools.database.can.Message` (the DBC is the single source): each signal's start
bit, length, signedness, scale, offset and value table. From that it writes the Python
source of two straight-line functions, one to encode and one to decode the frame, and
compiles them once, as :func:`collections.namedtuple` does for its classes. Where every
signal is whole bytes on a byte boundary, the frame is one :class:`struct.Struct` (built
from the DBC, never written by hand) and decoding is one ``unpack_from`` and one dict;
elsewhere it is one ``int.from_bytes``, a shift and mask per signal and one dict.
Encoding is the reverse. No layout is ever written by hand, and the
generated source is kept in :attr:`FrameCodec.source` for anyone who wants to read it.

Why: the simulated bench codes ~8 frames per 1 ms tick (both ends of every frame are in
the process), and cantools' generic path (two bitstruct passes, a dict of raw values,
per-signal conversion calls) costs 2.3-2.8x these functions per frame (3.5x where the
struct layout applies), measured side by side. A real bench codes a frame once; it
gains less but loses nothing.

Exactness: the generated expressions are cantools' own (``raw * scale + offset`` to
decode; ``round((value - offset) / scale)`` to encode, or the conversion's
``numeric_scaled_to_raw`` where it does more), with the DBC's scale and offset objects
themselves, so results are equal bit for bit and type for type (an int stays an int).
``tests/test_can_codec.py`` holds every message of both DBC files to ``Message.encode``
and ``Message.decode``. What the layout cannot express (big-endian or float signals,
multiplexing, containers), choice names to encode, and value tables to decode go to
cantools itself, so every message and every call still codes.

Differences, both on input cantools refuses too: a raw value that does not fit its field
raises :class:`~cantools.database.EncodeError` (cantools without ``strict`` lets bitstruct
raise its own error); the set of signals given is not checked (as ``strict=False``).
"""

from __future__ import annotations

import struct

from cantools.database import DecodeError, EncodeError
from cantools.database.can import Message
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
)


def _compilable(msg: Message) -> bool:
    return (not msg.is_container and not msg.is_multiplexed()
            and all(s.byte_order == "little_endian" and not s.conversion.is_float
                    for s in msg.signals))


class FrameCodec:
    """Encode and decode one DBC message (see the module docstring)."""

    def __init__(self, msg: Message):
        self.message = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.length = msg.length
        self.compiled = _compilable(msg)
        self.has_choices = any(s.conversion.choices for s in msg.signals)
        self._ranges = tuple((s.name, s.minimum, s.maximum) for s in msg.signals)
        self.source = ""
        if self.compiled:
            self.source, namespace = _generate(msg)
            exec(compile(self.source, f"<FrameCodec {msg.name}>", "exec"), namespace)
            self._encode_scaled = namespace["encode_scaled"]
            self._encode_raw = namespace["encode_raw"]
            self._decode_scaled = namespace["decode_scaled"]
            self._decode_raw = namespace["decode_raw"]
            self._encode_saturated = namespace["encode_saturated"]

    def encode(self, values: dict[str, float], scaling: bool = True) -> bytes:
        """The frame's data for ``values`` (physical, or raw with ``scaling=False``), as
        ``Message.encode(values, scaling=scaling, strict=False)`` returns it."""
        if self.compiled:
            try:
                return (self._encode_scaled if scaling else self._encode_raw)(values)
            except TypeError:  # a choice name or a NamedSignalValue: cantools knows them
                pass
        return self.message.encode(values, scaling=scaling, strict=False)

    def decode(self, data: bytes | bytearray, decode_choices: bool = True,
               scaling: bool = True) -> dict:
        """The signal values in a frame's ``data``, as ``Message.decode(data,
        decode_choices, scaling)`` returns them (too short: DecodeError; longer: the
        excess is ignored)."""
        if self.compiled and not (decode_choices and self.has_choices):
            return (self._decode_scaled if scaling else self._decode_raw)(data)
        return self.message.decode(data, decode_choices=decode_choices, scaling=scaling)

    def encode_saturated(self, values: dict[str, float]) -> bytes:
        """Encode physical values, each clipped to its signal's DBC range first: what a
        device does with a measurement beyond its frame's range."""
        if self.compiled:
            try:
                return self._encode_saturated(values)
            except TypeError:  # a choice name: clip (it raises as before) or cantools
                pass
        clipped = {}
        for name, lo, hi in self._ranges:
            v = values[name]
            if lo is not None and v < lo:
                v = lo
            if hi is not None and v > hi:
                v = hi
            clipped[name] = v
        return self.encode(clipped)


def _generate(msg: Message) -> tuple[str, dict]:
    """Source of the four coding functions of ``msg`` and the namespace they run in (the
    DBC's own scale, offset and conversion objects, by name)."""
    ns: dict = {"DecodeError": DecodeError, "EncodeError": EncodeError,
                "from_bytes": int.from_bytes}
    n = msg.length
    enc_scaled, enc_raw, enc_sat, dec_scaled, dec_raw, packs, out_scaled, out_raw = (
        [] for _ in range(8))
    for k, s in enumerate(msg.signals):
        conv, name = s.conversion, repr(s.name)
        mask = (1 << s.length) - 1
        lo, hi = ((-(1 << (s.length - 1)), (1 << (s.length - 1)) - 1) if s.is_signed
                  else (0, mask))
        ns[f"S{k}"], ns[f"O{k}"] = conv.scale, conv.offset
        ns[f"TO_RAW{k}"], ns[f"TO_SCALED{k}"] = conv.numeric_scaled_to_raw, conv.raw_to_scaled
        ns[f"E{k}"] = f"{msg.name}.{s.name}: raw value {{}} does not fit its field ({lo}..{hi})"
        # Encode: cantools' numeric_scaled_to_raw, inlined where it is one expression.
        if type(conv) is IdentityConversion:
            to_raw = f"round(values[{name}])"
        elif type(conv) is LinearConversion:
            to_raw = f"round((values[{name}] - O{k}) / S{k})"
        else:  # LinearIntegerConversion (divmod), NamedSignalConversion: call it
            to_raw = f"TO_RAW{k}(values[{name}])"
        check = f"    if not {lo} <= r{k} <= {hi}: raise EncodeError(E{k}.format(r{k}))"
        enc_scaled += [f"    r{k} = {to_raw}", check]
        # Saturated: the value clipped to the signal's DBC range, then as encode_scaled.
        enc_sat.append(f"    v{k} = values[{name}]")
        if s.minimum is not None:
            ns[f"LO{k}"] = s.minimum
            enc_sat.append(f"    if v{k} < LO{k}: v{k} = LO{k}")
        if s.maximum is not None:
            ns[f"HI{k}"] = s.maximum
            enc_sat.append(f"    if v{k} > HI{k}: v{k} = HI{k}")
        enc_sat += [f"    r{k} = {to_raw.replace(f'values[{name}]', f'v{k}')}", check]
        enc_raw += [f"    r{k} = round(values[{name}])", check]
        packs.append(f"((r{k} & {mask}) << {s.start})" if s.start else f"(r{k} & {mask})")
        # Decode: the field, sign-extended, then cantools' raw_to_scaled.
        field = f"(p >> {s.start}) & {mask}" if s.start else f"p & {mask}"
        dec = [f"    r{k} = {field}"]
        if s.is_signed:
            dec.append(f"    if r{k} > {mask >> 1}: r{k} -= {mask + 1}")
        dec_scaled += dec
        dec_raw += dec
        if type(conv) is IdentityConversion:
            scaled = f"r{k}"
        elif type(conv) in (LinearConversion, LinearIntegerConversion):
            scaled = f"r{k} * S{k} + O{k}"
        else:
            scaled = f"TO_SCALED{k}(r{k}, False)"
        out_scaled.append(f"{name}: {scaled}")
        out_raw.append(f"{name}: r{k}")
    layout = _struct_layout(msg)
    raws = ", ".join(f"r{k}" for k in range(len(msg.signals)))
    if layout is not None:
        # Every field whole bytes: one struct call packs or unpacks them all, and checks
        # each field's range as it packs.
        ns["LAYOUT"] = struct.Struct(layout)
        ns["EFIT"] = f"{msg.name}: a raw value does not fit its field"
        enc_scaled, enc_raw, enc_sat = ([line for line in lines if not line.startswith(
            "    if not")] for lines in (enc_scaled, enc_raw, enc_sat))
        pack = ["    try:", f"        return LAYOUT.pack({raws})", "    except StructError:",
                "        raise EncodeError(EFIT) from None"]
        ns["StructError"] = struct.error
        dec_scaled = dec_raw = []
        head = [f"    if len(data) < {n}:",
                f"        raise DecodeError('Wrong data size: ' + str(len(data)) + "
                f"' instead of {n} bytes')",
                f"    {raws}{',' if len(msg.signals) == 1 else ''} = LAYOUT.unpack_from(data)"]
    else:
        packed = " | ".join(packs) or "0"
        pack = [f"    return ({packed}).to_bytes({n}, 'little')"]
        head = [f"    if len(data) != {n}:",
                f"        if len(data) < {n}:",
                f"            raise DecodeError('Wrong data size: ' + str(len(data)) + "
                f"' instead of {n} bytes')",
                f"        data = data[:{n}]",
                "    p = from_bytes(data, 'little')"]
    lines = (["def encode_scaled(values):", *enc_scaled, *pack, "",
              "def encode_raw(values):", *enc_raw, *pack, "",
              "def encode_saturated(values):", *enc_sat, *pack, "",
              "def decode_scaled(data):", *head, *dec_scaled,
              f"    return {{{', '.join(out_scaled)}}}", "",
              "def decode_raw(data):", *head, *dec_raw,
              f"    return {{{', '.join(out_raw)}}}", ""])
    return "\n".join(lines), ns


_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
                 (32, False): "I", (32, True): "i", (64, False): "Q", (64, True): "q"}


def _struct_layout(msg: Message) -> str | None:
    """A little-endian :mod:`struct` format for ``msg`` when each of its signals is a
    whole number of bytes on a byte boundary (unused bytes: pad), else None."""
    fields = sorted(msg.signals, key=lambda s: s.start)
    if [s.name for s in fields] != [s.name for s in msg.signals]:
        return None  # struct unpacks in frame order; keep the DBC's signal order simple
    fmt, pos = "<", 0
    for s in fields:
        code = _STRUCT_CODES.get((s.length, s.is_signed))
        if code is None or s.start % 8 or s.start < pos:
            return None
        fmt += "x" * ((s.start - pos) // 8) + code
        pos = s.start + s.length
    if pos > 8 * msg.length:
        return None
    return fmt + "x" * (msg.length - pos // 8)
