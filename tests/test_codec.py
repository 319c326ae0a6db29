"""The compiled frame codec (``drivers.protocol.FrameLayout``) against cantools' own, on every message of
both DBCs: the same bytes for the same values, the same values (and types) for the same bytes, and the
same refusals. The DBC stays the single source of truth only if the two never differ."""

from __future__ import annotations

import math
import random

import cantools
import pytest

from drivers.codec import FrameLayout
from drivers.protocol import DBC_PATH, Protocol
from myod.shipped import SHIPPED

DBCS = {"myod boards": DBC_PATH, "motor boards": SHIPPED / "motorboard-example.dbc"}
FRAMES_PER_MESSAGE = 300


def messages(name: str) -> list[cantools.database.Message]:
    return cantools.database.load_file(str(DBCS[name])).messages


def random_raw(signal, rng: random.Random) -> int | float:
    """A raw value the signal's bits can hold, its edges more often than chance would pick them."""
    if signal.is_float:
        return rng.choice([0.0, -0.0, 1.5, -4000.0, 4000.0, rng.uniform(-1e6, 1e6), rng.uniform(-1, 1)])
    low, high = (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1) if signal.is_signed \
        else (0, (1 << signal.length) - 1)
    return rng.choice([low, high, 0, rng.randint(low, high), rng.randint(low, high)])


def each_message(dbc: str, seed: int):
    """(message, its compiled layout, a seeded random source, the try's number), FRAMES_PER_MESSAGE times
    for every message of the DBC."""
    rng = random.Random(seed)
    for message in messages(dbc):
        layout = FrameLayout.of(message)
        for i in range(FRAMES_PER_MESSAGE):
            yield message, layout, rng, i


def same(a: dict, b: dict) -> bool:
    """Equal values of equal types, a NaN equal to a NaN."""
    return a.keys() == b.keys() and all(
        type(a[k]) is type(b[k]) and (a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k]))) for k in a)


@pytest.mark.parametrize("dbc", DBCS)
def test_every_shipped_message_compiles(dbc):
    """The speed is for every frame the daemon sends or reads, not for some."""
    assert all(FrameLayout.of(m) is not None for m in messages(dbc))


@pytest.mark.parametrize("dbc", DBCS)
def test_the_compiled_codec_packs_exactly_as_cantools(dbc):
    for message, layout, rng, _ in each_message(dbc, 7):
        values = {}
        for s in message.signals:
            scaled = s.conversion.raw_to_scaled(random_raw(s, rng), False)
            if not s.is_float and s.scale != 1:  # between two steps: both must round alike
                scaled += rng.choice([0.0, 0.5, -0.5, rng.uniform(-0.49, 0.49)]) * s.scale
            values[s.name] = scaled
        try:
            expected = message.encode(values, strict=False)
        except OverflowError:  # rounded past the last step: the compiled codec refuses it too
            with pytest.raises(OverflowError):
                layout.encode(values)
            continue
        assert layout.encode(values) == expected, (message.name, values)


@pytest.mark.parametrize("dbc", DBCS)
def test_the_compiled_codec_reads_exactly_as_cantools(dbc):
    for message, layout, rng, i in each_message(dbc, 11):
        data = bytes(rng.choice([0, 0xFF, rng.randrange(256)]) if i % 3 == 0 else rng.randrange(256)
                     for _ in range(message.length))
        assert same(layout.decode(data), message.decode(data, decode_choices=False)), (message.name, data.hex())


def test_values_the_bits_cannot_hold_are_refused_as_cantools_refuses_them():
    message = cantools.database.load_file(str(DBC_PATH)).get_message_by_name("Setpoints_B0")
    layout = FrameLayout.of(message)
    good = {"Mode": 1, "Setpoint0": 163.83, "Setpoint1": -163.84, "Setpoint2": 0.0, "Setpoint3": 0.0}
    assert layout.encode(good) == message.encode(good, strict=False)
    for bad, error in ((163.84, OverflowError), (-163.85, OverflowError), (math.nan, ValueError)):
        values = {**good, "Setpoint0": bad}
        with pytest.raises(error):
            message.encode(values, strict=False)
        with pytest.raises(error):
            layout.encode(values)
    with pytest.raises(KeyError):
        layout.encode({"Mode": 1})


def test_whole_byte_frames_packed_in_one_struct_call_refuse_what_cantools_refuses():
    """The motor boards' frames take ``struct``'s fast path; out of range it must still be cantools' error."""
    db = cantools.database.load_file(str(SHIPPED / "motorboard-example.dbc"))
    aux = next(m for m in db.messages if {s.name for s in m.signals} >= {"Current", "Spring"})
    command = next(m for m in db.messages if any(s.name == "DutyCycle" for s in m.signals))
    good = {s.name: 0 for s in aux.signals} | {"Current": -32768, "Spring": 32767}
    assert FrameLayout.of(aux).encode(good) == aux.encode(good, strict=False)
    duty = {"DutyCycle": -4000.0, "Unused": 0.0}
    assert FrameLayout.of(command).encode(duty) == command.encode(duty, strict=False)
    for layout, message, values, error in (
            (FrameLayout.of(aux), aux, {**good, "Current": 32768}, OverflowError),
            (FrameLayout.of(aux), aux, {**good, "Spring": -32769}, OverflowError),
            (FrameLayout.of(aux), aux, {**good, "Spring": math.nan}, ValueError)):
        with pytest.raises(error):
            message.encode(values, strict=False)
        with pytest.raises(error):
            layout.encode(values)


def test_a_message_the_layout_cannot_compile_is_left_to_cantools():
    """A big-endian signal: no layout, and Protocol still codes it (through cantools)."""
    text = ('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: Host\n\nBO_ 16 Probe_M0: 2 Host\n'
            ' SG_ Value : 7|16@0- (1,0) [-32768|32767] "" Host\n')
    protocol = Protocol(text=text)
    assert FrameLayout.of(protocol.message("Probe", 0)) is None
    frame = protocol.decode(protocol.encode("Probe", 0, checked=False, Value=-2))
    assert frame.signals == {"Value": -2}
