"""Recordings: MCAP files with JSON messages and a JSON Schema per channel (they open in Foxglove).

One channel per Zenoh key (``myod/<robot>/state``, ``/controller``, ``/events``) plus the simulator's
``/ground_truth``, and Foxglove's topics in its well-known schemas (``/tf``, ``/scene``, ``/muscles``,
``/log``: ``myod.interfaces.foxglove_messages``); the config goes in as an attachment at the start. Chunks are small (32 KiB) and
zstd-compressed. Each chunk reaches the disk in one write together with a provisional footer (no
summary), which the next write overwrites: a recording cut off by SIGKILL or power loss is a valid MCAP
file up to its last chunk, which the standard ``mcap`` reader reads (linearly, as a file without a
summary). Message times are epoch nanoseconds: the wall clock at the recording's first message plus
robot time, or, for lockstep simulation, ``myod.backend.SIM_EPOCH_S`` plus simulated time (runs reproduce byte for
byte in their messages).
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from pathlib import Path
from typing import IO, Iterator

import yaml
from foxglove import Schema
from mcap.data_stream import RecordBuilder
from mcap.records import Attachment, Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from myod.interfaces import messages
from myod.interfaces.foxglove_messages import TOPICS as FOXGLOVE_TOPICS
from myod.interfaces.messages import SCHEMAS, MessageBuilder
from myod.control.observer import Observer

CHUNK_BYTES = 32 * 1024
log = logging.getLogger(__name__)


def _provisional_end() -> bytes:
    """A footer without a summary, and the closing magic: what makes a file cut here a valid MCAP."""
    builder = RecordBuilder()
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(builder)
    return builder.end() + MCAP0_MAGIC


PROVISIONAL_END = _provisional_end()


class _ChunkedFile:
    """The MCAP writer's file: small records wait in memory; a chunk (or an attachment) goes to disk with
    everything before it and a provisional end in one write, which the next write overwrites."""

    def __init__(self, path: Path) -> None:
        self._file: IO[bytes] = path.open("wb", buffering=0)
        self._pending = bytearray()
        self._written = 0  # bytes of the recording proper on disk (the provisional end not counted)

    def write(self, data: bytes) -> int:
        self._pending += data
        if len(data) >= 1024:  # chunks and attachments, not the small records in between
            self._commit(PROVISIONAL_END)
        return len(data)

    def _commit(self, end: bytes) -> None:
        self._file.seek(self._written)
        self._file.write(bytes(self._pending) + end)
        self._written += len(self._pending)
        self._pending.clear()

    def tell(self) -> int:
        return self._written + len(self._pending)

    def flush(self) -> None:
        self._commit(PROVISIONAL_END)

    def close(self) -> None:
        self._commit(b"")  # the writer's own summary and footer are the end now
        self._file.truncate(self._written)
        self._file.close()


class Recorder:
    def __init__(self, path: str | Path, robot: str, config_text: str | None = None,
                 epoch_s: float | None = None) -> None:
        """``epoch_s``: the epoch time of robot time 0 (None: the wall clock, fixed at the first message)."""
        self.path = Path(path)
        self.prefix = f"myod/{robot}"
        self.epoch_s = epoch_s
        self._file = _ChunkedFile(self.path)
        self._writer = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="myod")
        self._channels: dict[str, int] = {}
        self.messages = 0
        if config_text is not None:
            now = time.time_ns()
            self._writer.add_attachment(now, now, "config.yaml", "application/yaml", config_text.encode())
            self._file.flush()

    def _channel(self, topic: str, schema: str | Schema, encoding: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            if isinstance(schema, str):  # one of myod's own
                schema = Schema(name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode())
            schema_id = self._writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
            channel = self._writer.register_channel(topic=f"{self.prefix}/{topic}", message_encoding=encoding,
                                                    schema_id=schema_id)
            self._channels[topic] = channel
        return channel

    def epoch_ns(self, log_time_s: float) -> int:
        """Robot time as epoch nanoseconds (the wall clock's epoch is fixed at the first call)."""
        if self.epoch_s is None:
            self.epoch_s = time.time() - log_time_s
        return round((self.epoch_s + log_time_s) * 1e9)

    def write(self, topic: str, schema: str | Schema, payload: str | bytes, log_time_s: float,
              encoding: str = "json") -> None:
        """``topic``: state, controller, events, ... (after myod/<robot>/); ``schema``: a myod schema name or
        a Foxglove one; ``log_time_s``: robot time."""
        ns = self.epoch_ns(log_time_s)
        data = payload.encode() if isinstance(payload, str) else payload
        self._writer.add_message(self._channel(topic, schema, encoding), log_time=ns, data=data, publish_time=ns)
        self.messages += 1

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


MAX_RECORD_BYTES = 64 << 20  # no record of a myod file comes near this
MAX_CHUNK_BYTES = 16 << 20  # a chunk's uncompressed size (myod writes 32 KiB): bounds what decompression takes


class RecordingError(ValueError):
    """A recording that is corrupt or truncated; the message names the offset."""


class RecordingReader:
    """A recording read defensively, for files from anywhere: every chunk's CRC checked, record lengths
    and decompressed sizes bounded, a damaged or truncated part named with its offset (RecordingError;
    with ``partial``, what comes before it is read and ``damage`` says where it stopped); JSON messages
    that do not decode to an object are skipped and counted in ``skipped``."""

    def __init__(self, path: str | Path, partial: bool = False) -> None:
        self.path, self.partial = Path(path), partial
        self.skipped: Counter[str] = Counter()
        self.damage: str | None = None

    def records(self) -> Iterator:
        with open(self.path, "rb") as f:
            records = iter(StreamReader(f, emit_chunks=True, validate_crcs=True,
                                        record_size_limit=MAX_RECORD_BYTES).records)
            while True:
                offset = f.tell()
                try:
                    record = next(records)
                    if isinstance(record, Chunk):
                        if record.uncompressed_size > MAX_CHUNK_BYTES:
                            raise RecordingError(f"a chunk declares {record.uncompressed_size} bytes uncompressed "
                                                 f"(at most {MAX_CHUNK_BYTES} are read)")
                        yield from breakup_chunk(record, validate_crc=True)
                    else:
                        yield record
                except StopIteration:
                    return
                except Exception as exc:  # noqa: BLE001 - whatever the damage, the same report
                    self._damaged(offset, exc)
                    return

    def _damaged(self, offset: int, exc: Exception) -> None:
        what = f"{self.path}: corrupt or truncated at byte {offset} ({type(exc).__name__}: {exc})"
        if not self.partial:
            raise RecordingError(f"{what}; --partial reads what comes before it")
        self.damage = what
        log.warning("%s: read up to there (--partial)", what)

    def messages(self) -> Iterator[tuple[str, float, dict]]:
        """(topic, log time in s, decoded message) for every JSON message (Foxglove's protobuf topics
        are left to Foxglove)."""
        channels: dict[int, str | None] = {}
        for record in self.records():
            if isinstance(record, Channel):
                channels[record.id] = record.topic if record.message_encoding == "json" else None
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id, "")
                if topic is None:
                    continue
                try:
                    message = json.loads(record.data)
                except ValueError:
                    message = None
                if not topic or not isinstance(message, dict):
                    self.skipped["malformed message" if topic else "message on no channel"] += 1
                    continue
                yield topic, record.log_time / 1e9, message
        if self.skipped:
            log.warning("%s: skipped %s", self.path, ", ".join(f"{n} {why}" for why, n in self.skipped.items()))

    def attachments(self) -> dict[str, bytes]:
        return {r.name: r.data for r in self.records() if isinstance(r, Attachment)}


def read_messages(path: str | Path, partial: bool = False) -> Iterator[tuple[str, float, dict]]:
    """``RecordingReader(path, partial).messages()``."""
    return RecordingReader(path, partial).messages()


def read_snapshot(path: str | Path, at: float | None = None, partial: bool = False) -> dict:
    """The last controller snapshot at or before ``at`` seconds (None: the last one in the file)."""
    found = None
    for topic, _, message in read_messages(path, partial):
        if topic.endswith("/snapshot") and (at is None or message.get("time", float("inf")) <= at + 1e-9):
            found = message
    if found is None:
        raise ValueError(f"{path}: no controller snapshot" + ("" if at is None else f" at or before t = {at:g} s")
                         + " (snapshots are written once a second by myod run --record while the controller runs)")
    return found


def read_attachments(path: str | Path, partial: bool = False) -> dict[str, bytes]:
    return RecordingReader(path, partial).attachments()


class LoopRecorder(Observer):
    """Writes what a running loop publishes (and the simulator's ground truth) into an MCAP file: an
    observer of the loop, sharing the message builder with Zenoh when both are on."""

    def __init__(self, path: str | Path, config, loop, builder: MessageBuilder | None = None,
                 epoch_s: float | None = None) -> None:
        self._m = messages
        self.builder = builder or MessageBuilder(loop)
        # The effective config (file plus command-line overrides), as YAML.
        effective = yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False)
        self.recorder = Recorder(path, config.robot, effective, epoch_s)

    def on_event(self, event) -> None:
        self.recorder.write("events", self._m.EVENT, self.builder.event(event), event.time)
        self._foxglove(*self.builder.foxglove.log(event, self.recorder.epoch_ns(event.time)), event.time)

    def _foxglove(self, topic: str, payload: bytes, t: float) -> None:
        schema, encoding = FOXGLOVE_TOPICS[topic]
        self.recorder.write(topic, schema, payload, t, encoding)

    def on_cycle(self, cycle) -> None:
        t = cycle.measurement.time
        self.recorder.write("state", self._m.STATE, self.builder.state(cycle), t)
        self._foxglove("muscles", self.builder.muscles_json(cycle), t)
        fox = self.builder.foxglove
        scene = self.builder.scene(cycle) if fox.scene_due(cycle) else None
        if scene is not None:
            for topic, payload in fox.scene(cycle, scene, self.recorder.epoch_ns(t)):
                self._foxglove(topic, payload, t)
        truth = self.builder.ground_truth(cycle)
        if truth is not None:
            self.recorder.write("ground_truth", self._m.GROUND_TRUTH, truth, t)
        nudge = self.builder.nudge(cycle)
        if nudge is not None:  # imposed motion, on a channel of its own (analyses tell it from DEP's)
            self.recorder.write("nudge", self._m.NUDGE, nudge, t)
        if self.builder.controller_due(cycle):
            self.recorder.write("controller", self._m.CONTROLLER, self.builder.controller(cycle), t)
        if self.builder.snapshot_due(cycle):
            self.recorder.write("snapshot", self._m.SNAPSHOT, self.builder.snapshot(cycle), t)

    def stop(self) -> None:
        self.recorder.close()
