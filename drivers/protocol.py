"""The muscle-board CAN protocol, as defined by ``configs/myoarm.dbc`` (the single source of truth).

The DBC is read by cantools only: every signal's place, length, sign, scaling and range comes from it.
The frames of every cycle are packed and unpacked by ``drivers.codec.FrameLayout``, compiled from
cantools' signals; the checked encodes of bring-up stay with cantools' strict mode. Frames are named
``<Kind>_<B|M><node>`` in the DBC (``Status_M3``, ``Setpoints_B0``); this module turns them into
``(kind, node, signals)`` and back, and rejects what the DBC does not allow with a reason the driver
counts: an unknown ID, a wrong length, a value outside the signal's range.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import can
import cantools

from drivers.codec import FrameLayout
from myod.shipped import SHIPPED

DBC_PATH = SHIPPED / "myoarm.dbc"
SLOTS_PER_BOARD = 4

@functools.lru_cache(maxsize=4)
def _load(path: str) -> cantools.database.Database:
    return cantools.database.load_file(path)


def value_table(kind: str, signal: str, dbc_path: Path = DBC_PATH) -> dict[str, int]:
    """A signal's value table (the DBC's VAL_ line) as {name: value}: enumerations live in the DBC only."""
    db = _load(str(dbc_path))
    message = next(m for m in db.messages if m.name == kind or m.name.startswith(kind + "_"))
    return {str(name): int(value) for value, name in message.get_signal_by_name(signal).choices.items()}


# Board states, set-point modes, commands, fault codes and latched-fault bits, as the DBC's value tables
# name them (a name that is not there fails at import: the DBC and the code cannot drift apart).
_STATE = value_table("Heartbeat", "State")
BOOT, UNCONFIGURED, READY, ARMED, HOLD, FAULT = (_STATE[n] for n in ("BOOT", "UNCONFIGURED", "READY", "ARMED",
                                                                      "HOLD", "FAULT"))
STATE_NAMES = {value: name for name, value in _STATE.items()}
_MODE = value_table("Setpoints", "Mode")
MODE_HOLD, MODE_POSITION, MODE_DISPLACEMENT = _MODE["HOLD"], _MODE["POSITION"], _MODE["DISPLACEMENT"]
_CMD = value_table("Command", "Command")
CMD_TIMEOUT, CMD_PRETENSION, CMD_STATUS_PERIOD, CMD_ARM, CMD_DISARM, CMD_CLEAR_FAULTS, CMD_REBOOT, CMD_HOLD_POSITION = (
    _CMD[n] for n in ("TIMEOUT", "PRETENSION", "STATUS_PERIOD", "ARM", "DISARM", "CLEAR_FAULTS", "REBOOT",
                      "HOLD_POSITION"))
_FAULT = value_table("Fault", "Code")
FAULT_HOST_TIMEOUT, FAULT_ESTOP, FAULT_OVER_TENSION = _FAULT["HOST_TIMEOUT"], _FAULT["ESTOP"], _FAULT["OVER_TENSION"]
FAULT_NAMES = {value: name for name, value in _FAULT.items()}
LATCHED_BITS = value_table("Heartbeat", "LatchedFaults")  # {name: bit}
LATCHED_HOST_TIMEOUT, LATCHED_ESTOP = LATCHED_BITS["HOST_TIMEOUT"], LATCHED_BITS["ESTOP"]


def latched_names(bits: int) -> list[str]:
    return [name for name, bit in LATCHED_BITS.items() if bits & bit]


class FrameError(ValueError):
    """A frame the protocol does not allow; ``reason`` is a short key the driver counts."""

    def __init__(self, reason: str, detail: str, kind: str | None = None, node: int | None = None) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.kind, self.node = kind, node  # the frame's, where its ID is known (a board's bad frame)


@dataclass(frozen=True)
class Frame:
    kind: str
    node: int | None
    signals: dict[str, float]
    timestamp: float = 0.0  # when the frame was received (the bus's clock)


_NAME = re.compile(r"^(?P<kind>[A-Za-z]+)(?:_(?P<scope>[BM])(?P<node>\d+))?$")


class Protocol:
    """The DBC, indexed for the hot path: one dict lookup per frame each way."""

    def __init__(self, dbc_path: Path | str = DBC_PATH, *, text: str | None = None) -> None:
        """The DBC at ``dbc_path``, or given as ``text`` (a DBC made for a config's IDs)."""
        self.db = cantools.database.load_string(text) if text is not None else cantools.database.load_file(str(dbc_path))
        self._by_id: dict[int, tuple[str, int | None, cantools.database.Message, list, FrameLayout | None]] = {}
        self._by_kind: dict[tuple[str, int | None], cantools.database.Message] = {}
        self._layouts: dict[tuple[str, int | None], FrameLayout | None] = {}
        for message in self.db.messages:
            match = _NAME.match(message.name)
            if match is None:
                raise ValueError(f"{dbc_path}: message name {message.name!r} is not <Kind>_<B|M><n>")
            node = None if match["node"] is None else int(match["node"])
            limits = [(s.name, s.minimum, s.maximum, abs(s.scale) / 2) for s in message.signals]
            layout = FrameLayout.of(message)
            self._by_id[message.frame_id] = (match["kind"], node, message, limits, layout)
            self._by_kind[(match["kind"], node)] = message
            self._layouts[(match["kind"], node)] = layout
        self.n_boards = 1 + max((node for (kind, node) in self._by_kind if kind == "Setpoints"), default=-1)
        self.n_muscles = 1 + max((node for (kind, node) in self._by_kind if kind == "Status"), default=-1)

    def message(self, kind: str, node: int | None = None) -> cantools.database.Message:
        try:
            return self._by_kind[(kind, node)]
        except KeyError:
            raise KeyError(f"the DBC has no {kind} frame for node {node}") from None

    def encode(self, kind: str, node: int | None = None, *, checked: bool = True, **signals: float) -> can.Message:
        """A frame ready to send. Values outside the DBC's ranges raise (cantools' strict mode).

        ``checked=False`` skips that check and packs with the compiled layout: only for the per-cycle
        frames whose values the caller has already clamped into range (set points, status, duty).
        """
        message = self.message(kind, node)
        layout = None if checked else self._layouts[(kind, node)]
        msg = can.Message(arbitration_id=message.frame_id, is_extended_id=False, dlc=message.length)
        # Immutable bytes, not the bytearray Message makes: every copy of the frame (python-can's virtual
        # bus deep-copies it per receiver) is then free. Halves the in-process cost of a frame.
        msg.data = layout.encode(signals) if layout is not None else message.encode(signals, strict=checked)
        return msg

    def signal_range(self, kind: str, node: int | None, signal: str) -> tuple[float, float]:
        s = self.message(kind, node).get_signal_by_name(signal)
        return s.minimum, s.maximum

    def decode(self, msg: can.Message) -> Frame:
        """Decode and validate a received frame; raise ``FrameError`` for anything not in the DBC."""
        if msg.is_error_frame:
            raise FrameError("error_frame", f"id 0x{msg.arbitration_id:x}")
        if msg.is_extended_id or msg.is_remote_frame:
            raise FrameError("unknown_id", f"{'extended' if msg.is_extended_id else 'remote'} frame "
                                           f"0x{msg.arbitration_id:x}")
        entry = self._by_id.get(msg.arbitration_id)
        if entry is None:
            raise FrameError("unknown_id", f"0x{msg.arbitration_id:03x}")
        kind, node, message, limits, layout = entry
        if msg.dlc != message.length or len(msg.data) != message.length:
            raise FrameError("wrong_length", f"{message.name} has {len(msg.data)} bytes, expected {message.length}",
                             kind, node)
        data = bytes(msg.data)
        signals = layout.decode(data) if layout is not None else message.decode(data, decode_choices=False)
        for name, low, high, tolerance in limits:
            value = signals[name]
            # Written so that NaN (a float signal) fails too: every comparison with NaN is False.
            if not ((low is None or value >= low - tolerance) and (high is None or value <= high + tolerance)) \
                    or value != value:
                raise FrameError("out_of_range", f"{message.name}.{name} = {value} outside [{low}, {high}]",
                                 kind, node)
        return Frame(kind, node, signals, msg.timestamp)


def frame_bits(dlc: int, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire for a classic CAN 2.0A data frame, interframe space included.

    47 + 8*dlc fixed bits; bit stuffing can add one bit per 4 of the 34 + 8*dlc bits from SOF to CRC.
    """
    bits = 47 + 8 * dlc
    return bits + ((34 + 8 * dlc - 1) // 4 if worst_case_stuffing else 0)


def bus_load(protocol: Protocol, muscle_ids: list[int], rate_hz: float, bitrate: float = 1e6) -> dict[str, float]:
    """Frames per second and worst-case bus load of the cyclic traffic for these muscles at this rate:
    per cycle one status per muscle, one set-point frame per board and a Sync; every 10th cycle one Aux
    per board; one heartbeat per board per second."""
    boards = sorted({board_of(i) for i in muscle_ids})
    per_cycle = [protocol.message("Status", i).length for i in muscle_ids]
    per_cycle += [protocol.message("Setpoints", b).length for b in boards] + [protocol.message("Sync").length]
    per_tenth = [protocol.message("Aux", b).length for b in boards]
    per_second = [protocol.message("Heartbeat", b).length for b in boards]
    bits = (rate_hz * sum(map(frame_bits, per_cycle)) + rate_hz / 10 * sum(map(frame_bits, per_tenth))
            + sum(map(frame_bits, per_second)))
    frames = rate_hz * len(per_cycle) + rate_hz / 10 * len(per_tenth) + len(per_second)
    return {"frames_per_s": frames, "bits_per_s": bits, "load": bits / bitrate}


def board_of(muscle_id: int) -> int:
    return muscle_id // SLOTS_PER_BOARD


def slot_of(muscle_id: int) -> int:
    return muscle_id % SLOTS_PER_BOARD
