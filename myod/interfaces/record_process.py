"""The recording in a process of its own: the loop's side packs numbers, the other side builds and writes.

Building a cycle's messages (JSON, Foxglove's protobuf scene) and adding them to the MCAP file costs about
as much as the cycle itself; in one process it is paid on the loop's thread (lockstep) or on the telemetry
thread that shares the loop's GIL (real time). ``RecordingProcess`` is an observer that, per cycle, packs
one compact record (``CycleCodec``: one float64 row, about 2 KB for 11 muscles, a few microseconds) with what the
messages read beyond it (the backend's observation as numbers, ``Observation.pack``; C when due; the
snapshot once a second) and sends records in batches through a pipe. The recording's process rebuilds each
``Cycle`` from its row, the backend's ground truth and scene from a ``Replica`` (the virtual arm rebuilt
from the same config), and runs the very ``LoopRecorder`` and ``MessageBuilder`` an in-process recording
runs: the file's messages are the same bytes (tests compare them).

Every cycle is recorded: when the recording's process falls behind, the pipe fills and the sender waits:
the loop itself in lockstep (a run is as fast as its recording), the telemetry thread in real time (which
drops cycles for every observer then, counted, as it always has: ``myod.interfaces.telemetry``). The
process ignores SIGINT and SIGTERM (the daemon's shutdown, ramp included, is still to be recorded) and ends
when the daemon closes the pipe, also when the daemon dies: the file then gets its summary all the same.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time
import traceback
from multiprocessing.connection import Connection

import numpy as np

from myod.backend import Command, Measurement, Observation, Replica
from myod.config import Config
from myod.control.observer import Cycle, Observer, WatchdogFlags
from myod.events import Event
from myod.interfaces.messages import Capture, MessageBuilder

log = logging.getLogger(__name__)

BATCH = 64  # items per send: one pipe write for a batch (lockstep sends ~7000 cycles a second)
FLUSH_S = 0.1  # real time: at most this much of the recording waits in the daemon
NICENESS = 10  # below the daemon and its clients: at 100 Hz it needs about 4 % of a core, in bursts
STOP_TIMEOUT_S = 60.0  # what is still in the pipe: seconds of cycles at most


class RecordingProcessError(RuntimeError):
    """The recording's process failed or vanished; the message carries its own report."""


class CycleCodec:
    """A ``Cycle`` (and the loop's numbers beside it) as one float64 row, and back, exactly."""

    HEADER = ("index", "time", "wall_time", "kappa_c", "reflexes", "overruns", "invalid_cycles", "controlling",
              "has_y", "has_nudge", "has_tension")

    def __init__(self, n: int, connected: np.ndarray) -> None:
        self.n, self.m = n, int(np.count_nonzero(connected))

    def encode(self, cycle: Cycle, params: tuple[float, ...], wall_time: float, kappa_c: float | None,
               tension: np.ndarray | None, observation: np.ndarray) -> bytes:
        m, f, n, k = cycle.measurement, cycle.flags, self.n, self.m
        header = (cycle.index, m.time, wall_time, np.nan if kappa_c is None else kappa_c, cycle.reflexes,
                  cycle.overruns, cycle.invalid_cycles, cycle.controlling, cycle.y is not None,
                  cycle.nudge is not None, tension is not None)
        zeros = np.zeros(max(n, k))
        return np.concatenate([
            header, params, m.x, m.l, m.s, m.valid, cycle.command.setpoint, f.reflex, f.release_blocked,
            f.over_tension, zeros[:k] if cycle.y is None else cycle.y, zeros[:k] if cycle.nudge is None else cycle.nudge,
            zeros[:n] if tension is None else tension, observation]).tobytes()

    def decode(self, row: bytes, param_names: tuple[str, ...], state: str, reason: str) -> tuple[Cycle, dict]:
        """(the cycle, {wall_time, kappa_c, tension, observation})."""
        values = np.frombuffer(row)
        head = dict(zip(self.HEADER, values[:len(self.HEADER)].tolist()))
        at = len(self.HEADER) + len(param_names)
        params = dict(zip(param_names, values[len(self.HEADER):at].tolist()))
        n, k = self.n, self.m
        x, l, s, valid, setpoint, reflex, blocked, over = (values[at + i * n:at + (i + 1) * n] for i in range(8))
        at += 8 * n
        y, nudge, tension = values[at:at + k], values[at + k:at + 2 * k], values[at + 2 * k:at + 2 * k + n]
        observation = values[at + 2 * k + n:]
        cycle = Cycle(
            index=int(head["index"]), measurement=Measurement(head["time"], l.copy(), s.copy(), x.copy(), valid != 0),
            y=y.copy() if head["has_y"] else None, command=Command(setpoint.copy()), state=state, reason=reason,
            controlling=bool(head["controlling"]), params=params,
            flags=WatchdogFlags(reflex != 0, blocked != 0, over != 0), reflexes=int(head["reflexes"]),
            overruns=int(head["overruns"]), invalid_cycles=int(head["invalid_cycles"]),
            nudge=nudge.copy() if head["has_nudge"] else None)
        kappa_c = head["kappa_c"]
        return cycle, {"wall_time": head["wall_time"], "kappa_c": None if kappa_c != kappa_c else kappa_c,
                       "tension": tension.copy() if head["has_tension"] else None, "observation": observation}


class RecordingProcess(Observer):
    """An observer that has ``LoopRecorder`` write the recording in a process of its own."""

    def __init__(self, path: str, config: Config, loop, builder: MessageBuilder, replica: Replica,
                 epoch_s: float | None = None) -> None:
        self.loop, self.builder = loop, builder
        self.codec = CycleCodec(len(config.muscles), loop.connected)
        context = multiprocessing.get_context("spawn")  # never fork a daemon with threads (Zenoh's, BLAS's)
        reader, self._pipe = context.Pipe(duplex=False)
        self._report, report_writer = context.Pipe(duplex=False)
        self.process = context.Process(target=_record, name="myod-recorder", daemon=True,
                                       args=(reader, report_writer, str(path), config, replica, epoch_s))
        self.process.start()
        log.info("recording to %s from a process of its own (pid %d)", path, self.process.pid)
        reader.close()
        report_writer.close()
        self._pending: list[tuple] = []
        self._last_flush = time.monotonic()
        self._said: tuple[str, str] | None = None
        self._param_names: tuple[str, ...] = ()
        self.failed: RecordingProcessError | None = None

    def on_cycle(self, cycle: Cycle) -> None:
        capture = self.builder.capture(cycle)
        pending = self._pending
        if (cycle.state, cycle.reason) != self._said:
            self._said = (cycle.state, cycle.reason)
            pending.append(("state", cycle.state, cycle.reason))
        if tuple(cycle.params) != self._param_names:
            self._param_names = tuple(cycle.params)
            pending.append(("params", self._param_names))
        if self.builder.controller_due(cycle):
            used, C = capture.matrices()  # sent later: copies (the live C changes next cycle)
            pending.append(("controller", cycle.index, np.array(used), np.array(C)))
        if self.builder.snapshot_due(cycle):
            pending.append(("snapshot", cycle.index, capture.snapshot()))
        m = cycle.measurement
        row = self.codec.encode(cycle, tuple(cycle.params.values()), capture.wall_time, self.loop.kappa_c,
                                self.loop.backend.tension_n(m.s), capture.packed_observation())
        pending.append(("cycle", row))
        if len(pending) >= BATCH or time.monotonic() - self._last_flush >= FLUSH_S:
            self._flush()

    def on_event(self, event: Event) -> None:
        self._pending.append(("event", event))

    def _flush(self) -> None:
        self._last_flush = time.monotonic()
        if not self._pending:
            return
        batch, self._pending = self._pending, []
        try:
            self._pipe.send(batch)
        except OSError as exc:  # the process is gone: say what it said
            self.failed = self._failure(f"could not hand it cycles ({type(exc).__name__})", self._read_report(1.0))
            raise self.failed from None

    def _read_report(self, timeout_s: float) -> str | None:
        """What the process said at its end ("done" or its error), None if it said nothing."""
        try:
            return self._report.recv() if self._report.poll(timeout_s) else None
        except (EOFError, OSError):
            return None

    def _failure(self, what: str, report: str | None) -> RecordingProcessError:
        self.process.join(1.0)
        return RecordingProcessError(f"the recording's process ended (exit code {self.process.exitcode}): {what}; "
                                     f"{report or 'it said nothing (killed?)'}")

    def stop(self) -> None:
        """Hand over what waits, let the process write it and close the file; its failure is raised here."""
        if self.failed is not None:
            raise self.failed
        try:
            self._flush()
            self._pipe.send([("stop",)])
        except OSError as exc:
            raise self._failure(f"could not stop it ({type(exc).__name__})", self._read_report(1.0)) from None
        finally:
            self._pipe.close()
        report = self._read_report(STOP_TIMEOUT_S)
        self.process.join(STOP_TIMEOUT_S)
        if self.process.is_alive():
            self.process.kill()
            raise RecordingProcessError(f"the recording's process did not finish within {STOP_TIMEOUT_S:g} s")
        if report != "done":
            raise self._failure("it did not finish the file", report)


# -- the recording's process --------------------------------------------------------------------------

class _BackendReplay:
    """What ``MessageBuilder`` asks of the backend, answered from the cycle being replayed."""

    def __init__(self) -> None:
        self.tension: np.ndarray | None = None

    def tension_n(self, s: np.ndarray) -> np.ndarray | None:
        return self.tension


class _LoopReplay:
    """What ``MessageBuilder`` and ``LoopRecorder`` read of the loop, as of the cycle being replayed."""

    def __init__(self, config: Config) -> None:
        self.config = config
        self.connected = np.array([m.connected for m in config.muscles])
        self.kappa_c: float | None = None
        self.backend = _BackendReplay()


class _ReplayCapture(Capture):
    """A cycle's capture as the loop took it (``Capture``), from what came through the pipe."""

    def __init__(self, cycle: Cycle, wall_time: float, observation: Observation,
                 matrices: tuple | None, snapshot: dict | None) -> None:
        self.cycle, self.wall_time = cycle, wall_time
        self._observation, self._matrices, self._snapshot = observation, matrices, snapshot

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        if self._matrices is None:
            raise RuntimeError(f"no controller matrix came with cycle {self.cycle.index}")
        return self._matrices

    def ground_truth(self) -> dict | None:
        return self._observation.ground_truth()

    def scene(self):
        return self._observation.scene()

    def snapshot(self) -> dict:
        if self._snapshot is None:
            raise RuntimeError(f"no snapshot came with cycle {self.cycle.index}")
        return self._snapshot

    def release(self) -> None:
        self._observation.release()


class _Replayer:
    """Turns the pipe's items back into the loop's cycles and events for a ``LoopRecorder``."""

    def __init__(self, path: str, config: Config, replica: Replica, epoch_s: float | None) -> None:
        from myod.interfaces.record import LoopRecorder

        replica.start()
        self.replica, self.loop = replica, _LoopReplay(config)
        self.codec = CycleCodec(len(config.muscles), self.loop.connected)
        self.builder = MessageBuilder(self.loop, has_scene=replica.has_scene)  # type: ignore[arg-type]
        self.recorder = LoopRecorder(path, config, self.loop, self.builder, epoch_s)
        self.state, self.reason, self.param_names = "", "", ()
        self.matrices: tuple[int, tuple] | None = None
        self.snapshot: tuple[int, dict] | None = None

    def handle(self, item: tuple) -> bool:
        """One item; False after the last."""
        kind = item[0]
        if kind == "cycle":
            self._cycle(item[1])
        elif kind == "event":
            self.recorder.on_event(item[1])
        elif kind == "state":
            self.state, self.reason = item[1], item[2]
        elif kind == "params":
            self.param_names = item[1]
        elif kind == "controller":
            self.matrices = (item[1], (item[2], item[3]))
        elif kind == "snapshot":
            self.snapshot = (item[1], item[2])
        elif kind == "stop":
            return False
        return True

    def _cycle(self, row: bytes) -> None:
        cycle, extra = self.codec.decode(row, self.param_names, self.state, self.reason)
        self.loop.kappa_c, self.loop.backend.tension = extra["kappa_c"], extra["tension"]
        capture = _ReplayCapture(
            cycle, extra["wall_time"], self.replica.observation(extra["observation"]),
            self.matrices[1] if self.matrices and self.matrices[0] == cycle.index else None,
            self.snapshot[1] if self.snapshot and self.snapshot[0] == cycle.index else None)
        self.builder.hand(capture)
        try:
            self.recorder.on_cycle(cycle)
        finally:
            capture.release()

    def close(self) -> None:
        self.recorder.stop()


def _record(pipe: Connection, report: Connection, path: str, config: Config, replica: Replica,
            epoch_s: float | None) -> None:
    """The recording's process: replay until told to stop or until the daemon is gone, then close the file."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the daemon decides when the recording ends
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.nice(NICENESS)
    replayer = None
    try:
        replayer = _Replayer(path, config, replica, epoch_s)
        running = True
        while running:
            try:
                batch = pipe.recv()
            except EOFError:  # the daemon died: what came is written, the file closed properly
                break
            for item in batch:
                running = replayer.handle(item)
                if not running:
                    break
        replayer.close()
        report.send("done")
    except BaseException:  # noqa: BLE001 - whatever it was, the daemon is told
        report.send(traceback.format_exc(limit=6).strip().splitlines()[-1])
        raise
