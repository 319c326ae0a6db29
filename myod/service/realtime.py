"""Real-time scheduling for the daemon, when the system permits it (and a clear word when not).

Every thread of the process, not only the control loop's: the loop shares the GIL with the telemetry
thread and with Zenoh's and Foxglove's callbacks. A thread at normal priority that holds the GIL and is
preempted by another program leaves the loop waiting for it, real-time priority or not. Measured at
200 Hz with 10 TUIs on the same two cores: the loop's thread alone at SCHED_FIFO, cycles started up to
14 ms late at p99 and 266 overran in 20 s; the whole process, 0.06 ms and none (docs/benchmarks.md).
This is what systemd's ``CPUSchedulingPolicy=fifo`` does too. Threads started later inherit it.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def usable_cpus() -> int:
    """The CPUs this process may run on (a container's or taskset's limit, not the machine's count)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _threads() -> list[int]:
    """This process's thread ids (Linux); [0], the calling thread, where /proc is not there."""
    try:
        return [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def take_realtime(priority: int | None) -> bool:
    """SCHED_FIFO at ``priority`` for every thread of this process. None: leave as is."""
    if not priority:
        return False
    try:
        for tid in _threads():
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # the thread ended meanwhile
                pass
    except PermissionError:
        log.warning("real-time scheduling (SCHED_FIFO %d) not permitted: running with normal scheduling. "
                    "Allow it with LimitRTPRIO=%d in the unit (or CAP_SYS_NICE / rtprio in limits.conf).",
                    priority, priority)
        return False
    except (AttributeError, OSError) as exc:
        log.warning("real-time scheduling (SCHED_FIFO %d) unavailable: %s; running with normal scheduling",
                    priority, exc)
        return False
    log.info("myod runs with SCHED_FIFO priority %d (all %d threads)", priority, len(_threads()))
    return True
