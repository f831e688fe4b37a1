"""FrameCodec (drivers/can_codec.py) against cantools itself, on every message of both DBCs.

The codec's layouts come from the DBC at start-up; these tests hold it to cantools' own
encode and decode, bit for bit and value for value (types included: an int stays an
int), over random values across each signal's range and random payloads.
"""

from __future__ import annotations

import random

import pytest
from cantools.database import DecodeError, EncodeError

from drivers.can_bus import encode_saturated, load_dbc
from drivers.can_codec import FrameCodec

MESSAGES = [m for name in ("acu.dbc", "load_io.dbc") for m in load_dbc(name).messages]


def _random_values(msg, rng, scaling):
    out = {}
    for s in msg.signals:
        lo = -(1 << (s.length - 1)) if s.is_signed else 0
        hi = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
        raw = rng.randint(lo, hi)
        out[s.name] = (raw * s.scale + s.offset) if scaling else raw
        if scaling and rng.random() < 0.5 and s.scale != 1:
            out[s.name] += rng.uniform(-0.49, 0.49) * s.scale  # between two codes
    return out


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_every_message_compiles(msg):
    assert FrameCodec(msg).compiled  # both DBCs are little-endian integer signals


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
@pytest.mark.parametrize("scaling", [True, False])
def test_encode_is_cantools_bit_for_bit(msg, scaling):
    rng = random.Random(msg.frame_id)
    codec = FrameCodec(msg)
    for _ in range(300):
        values = _random_values(msg, rng, scaling)
        assert codec.encode(values, scaling=scaling) == msg.encode(
            values, scaling=scaling, strict=False), values


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
@pytest.mark.parametrize("scaling", [True, False])
@pytest.mark.parametrize("choices", [True, False])
def test_decode_is_cantools_value_and_type(msg, scaling, choices):
    rng = random.Random(msg.frame_id + 1)
    codec = FrameCodec(msg)
    for _ in range(300):
        data = bytes(rng.getrandbits(8) for _ in range(msg.length + rng.choice((0, 0, 2))))
        ours = codec.decode(data, decode_choices=choices, scaling=scaling)
        theirs = msg.decode(data, decode_choices=choices, scaling=scaling)
        assert ours == theirs
        assert [type(v) for v in ours.values()] == [type(v) for v in theirs.values()]


def test_saturated_encode_matches_and_clips():
    msg = load_dbc("acu.dbc").get_message_by_name("ACU_CURRENTS")
    codec = FrameCodec(msg)
    values = {"i_a": 1e6, "i_b": -1e6, "i_c": 1.234, "i_rms": -5.0}
    assert codec.encode_saturated(values) == encode_saturated(msg, values)
    assert codec.decode(codec.encode_saturated(values)) == {
        "i_a": 327.67, "i_b": -327.68, "i_c": 1.23, "i_rms": 0.0}


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.name)
def test_saturated_encode_is_cantools_on_clipped_values(msg):
    """The compiled saturated encoder against cantools on the clipped values, with values
    far beyond each signal's range (both sides) as often as inside it."""
    rng = random.Random(msg.frame_id + 2)
    codec = FrameCodec(msg)
    for _ in range(300):
        values = _random_values(msg, rng, True)
        for s in msg.signals:
            if rng.random() < 0.5:
                span = (s.maximum or 0) - (s.minimum or 0) or 1.0
                values[s.name] += rng.choice((-3, 3)) * span
        assert codec.encode_saturated(values) == encode_saturated(msg, values), values


def test_refusals():
    msg = load_dbc("acu.dbc").get_message_by_name("ACU_MOTION")
    codec = FrameCodec(msg)
    with pytest.raises(DecodeError, match="Wrong data size"):
        codec.decode(b"\x00\x01")
    with pytest.raises(EncodeError, match="rod_position.*does not fit"):
        codec.encode({"rod_position": 400.0, "motor_speed": 0, "acu_mode": 0,
                      "drive_mode": 0})
    with pytest.raises(KeyError):
        codec.encode({"rod_position": 1.0})
    currents = FrameCodec(load_dbc("acu.dbc").get_message_by_name("ACU_CURRENTS"))
    assert "LAYOUT" in currents.source  # whole-byte fields: the struct layout
    with pytest.raises(EncodeError, match="ACU_CURRENTS.*does not fit"):
        currents.encode({"i_a": 400.0, "i_b": 0.0, "i_c": 0.0, "i_rms": 0.0})
    with pytest.raises(DecodeError, match="Wrong data size"):
        currents.decode(b"\x00" * 7)


def test_choice_names_go_to_cantools():
    db = load_dbc("acu.dbc")
    msg = db.get_message_by_name("BENCH_ACU_CMD")
    named = [s for s in msg.signals if s.choices]
    if not named:
        pytest.skip("no value table on BENCH_ACU_CMD")
    sig = named[0]
    name = str(next(iter(sig.choices.values())))
    values = {s.name: 0 for s in msg.signals}
    values[sig.name] = name
    assert FrameCodec(msg).encode(values) == msg.encode(values, strict=False)
