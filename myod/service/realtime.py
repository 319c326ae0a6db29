"""Real-time scheduling for the control thread, when the system permits it (and a clear word when not)."""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)


def take_realtime(priority: int | None) -> bool:
    """SCHED_FIFO at ``priority`` for the calling thread (the control loop's). None: leave as is."""
    if not priority:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        log.warning("real-time scheduling (SCHED_FIFO %d) not permitted: running with normal scheduling. "
                    "Allow it with LimitRTPRIO=%d in the unit (or CAP_SYS_NICE / rtprio in limits.conf).",
                    priority, priority)
        return False
    except (AttributeError, OSError) as exc:
        log.warning("real-time scheduling (SCHED_FIFO %d) unavailable: %s; running with normal scheduling",
                    priority, exc)
        return False
    log.info("control loop runs with SCHED_FIFO priority %d", priority)
    return True
