"""Frames packed and unpacked as integer arithmetic on the payload, compiled from cantools' signals.

cantools' own codec builds, merges and scales dictionaries per frame; the motor-board profile moves
3,300 frames per second of simulated time, and that cost was a third of a lockstep run's frame path.
``FrameLayout`` reads each signal's place, length, sign and scaling from cantools once (the DBC stays the
single source of truth) and does only shifts, masks and the scaling per frame: 1.5-2x faster than
cantools on this project's frames. ``tests/test_codec.py`` holds it to cantools bit for bit on random
frames of every message of both DBCs, with the same refusals.
"""

from __future__ import annotations

import struct

import cantools
from cantools.database.conversion import IdentityConversion, LinearConversion


class FrameLayout:
    """One DBC message as shifts and masks on its payload read as a little-endian integer.

    Only plain messages compile (no multiplexing, little-endian signals, floats of 32 or 64 bits on
    byte boundaries); ``FrameLayout.of`` answers None for the others, which cantools then codes. The
    arithmetic is cantools' conversions' own, written out (identity and linear scaling; other kinds
    call the conversion), so values and types match its codec exactly."""

    def __init__(self, message: cantools.database.Message) -> None:
        self.length = message.length
        self._fields = []  # (name, shift, mask, sign bit or 0, float format or None, scale, offset, conversion)
        for s in message.signals:
            fmt = {32: "<f", 64: "<d"}[s.length] if s.is_float else None
            conversion = getattr(s.conversion, "_conversion", s.conversion)  # a value table's numbers
            scale, offset = (1, 0) if isinstance(conversion, IdentityConversion) else (
                (conversion.scale, conversion.offset) if isinstance(conversion, LinearConversion) else (None, None))
            self._fields.append((s.name, s.start, (1 << s.length) - 1, (1 << (s.length - 1)) if s.is_signed else 0,
                                 fmt, scale, offset, conversion))
        self._struct = _whole_bytes(self._fields, self.length)  # one struct.unpack, where the signals allow

    @classmethod
    def of(cls, message: cantools.database.Message) -> "FrameLayout | None":
        plain = not message.is_multiplexed() and not message.is_container and all(
            s.byte_order == "little_endian" and (not s.is_float or (s.length in (32, 64) and s.start % 8 == 0))
            for s in message.signals)
        return cls(message) if plain else None

    def encode(self, signals: dict[str, float]) -> bytes:
        """As cantools' ``encode(strict=False)``: a missing signal is a KeyError, a value its bits cannot
        hold an OverflowError, NaN for an integer signal a ValueError."""
        if self._struct is not None:
            packer, names, floats = self._struct
            try:
                return packer.pack(*[signals[n] if f else round(signals[n]) for n, f in zip(names, floats)])
            except struct.error:
                pass  # out of range: the general path below raises cantools' error
        payload = 0
        for name, shift, mask, sign, fmt, scale, offset, conversion in self._fields:
            value = signals[name]
            if scale is None:
                raw = conversion.numeric_scaled_to_raw(value)
            elif scale == 1 and offset == 0:
                raw = value if fmt else round(value)
            else:
                raw = (value - offset) / scale
                raw = raw if fmt else round(raw)
            if fmt is not None:
                raw = int.from_bytes(struct.pack(fmt, raw), "little")
            elif not (-sign <= raw <= (mask >> 1 if sign else mask)):
                raise OverflowError(f"{'Signed' if sign else 'Unsigned'} integer value {raw} out of range.")
            payload |= (raw & mask) << shift
        return payload.to_bytes(self.length, "little")

    def decode(self, data: bytes) -> dict[str, float]:
        """As cantools' ``decode(decode_choices=False)``, for a payload of the message's length."""
        if self._struct is not None:
            packer, names, _ = self._struct
            return dict(zip(names, packer.unpack(data)))
        payload, out = int.from_bytes(data, "little"), {}
        for name, shift, mask, sign, fmt, scale, offset, conversion in self._fields:
            raw = (payload >> shift) & mask
            if fmt is not None:
                raw = struct.unpack(fmt, raw.to_bytes(4 if fmt == "<f" else 8, "little"))[0]
            elif raw & sign:
                raw -= mask + 1
            if scale is None:
                out[name] = conversion.raw_to_scaled(raw, False)
            else:
                out[name] = raw if scale == 1 and offset == 0 else raw * scale + offset
        return out


def _whole_bytes(fields: list, length: int):  # noqa: ANN202
    """(struct, names, which are floats) coding every signal in one ``struct`` call, where each is unscaled
    and fills whole bytes (1, 2, 4 or 8, integer or float): the motor boards' frames. None otherwise. 3x
    faster than the shifts on those frames, and they come at up to 22,000 a second (11 motors at 1 kHz)."""
    codes = {8: "b", 16: "h", 32: "i", 64: "q"}
    fmt, at, names, floats = "<", 0, [], []
    for name, shift, mask, sign, flt, scale, offset, _ in sorted(fields, key=lambda field: field[1]):
        bits = mask.bit_length()
        if shift % 8 or bits not in codes or (scale, offset) != (1, 0) or shift < 8 * at:
            return None
        code = flt[1] if flt else (codes[bits] if sign else codes[bits].upper())
        fmt += "x" * (shift // 8 - at) + code
        at, names, floats = shift // 8 + bits // 8, names + [name], floats + [flt is not None]
    return struct.Struct(fmt + "x" * (length - at)), tuple(names), tuple(floats)
