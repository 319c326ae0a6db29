"""Per-motor latches for the Myorobotics motor boards (the motor-board profile): the firmware safety
these boards do not have, kept on the host.

A board of that kind drives whatever duty it was last told, for as long as it has power. So each motor
is judged on its own, every cycle, the way a board's firmware would judge itself, and a motor that
fails a rule is *latched*: its duty is 0 from that cycle on (not slew-limited: braking is what duty 0
does), the loop never closes on its readings again, and it stays so until an operator clears it
(``clear_fault``); a rule still failing then latches it again at once. The rules:

- **stale**: no status frame of either kind for ``stale_after_cycles`` cycles (a silent board);
- **rejected**: a status frame for it that the profile refuses (omega NaN or infinite, wrong length);
- **implausible**: an encoder that moved further since its last frame than the motor can turn
  (``max_tendon_speed_m_s``), an omega beyond that speed, or a length far outside the calibrated range;
- **stalled**: driven (``|duty| >= stall_duty`` or ``|current| >= stall_current_ma``) for ``stall_s``
  in all since the encoder last moved ``stall_motion_m``: a motor that cannot turn, a frozen encoder;
- **over-current**: ``|current| >= over_current_ma`` for ``over_current_s``;
- **spring out of its range**: a spring reading below its zero by more than SPRING_BELOW_ZERO of full
  scale, or above full scale by more than SPRING_ABOVE_FULL: no spring can be, so its zero or its sign is
  not what the config says (an incremental encoder counts from where its board powered up). Read through
  them, a compressed spring looks slack and the reflex would wind it in for ever; latched at once;
- **runaway**: driven one way (``|duty| >= stall_duty``, the same sign since) while its encoder has
  moved more than ``stall_motion_m`` the other way, not counting frames in which it slowed down (a
  motor coasting on after its duty reversed) nor the push's first RUNAWAY_GRACE_S (frames on their way
  from before it): motor leads or encoder reversed against each other. The host's position loop would
  push ever harder the wrong way; the motor is stopped about 40 ms after its first push (at 100 Hz), not
  after ``stall_s`` at its end stop. A positive duty must make the encoder count up, whatever
  ``direction`` says about the tendon.

Pure numpy on the decoded values; the backend (``drivers.motorboard``) feeds it and obeys it.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)
JUMP_WINDOW_S = 0.1
SPRING_BELOW_ZERO = 0.05  # of full scale: noise and a zero a few counts off are not faults
SPRING_ABOVE_FULL = 0.10
RUNAWAY_GRACE_S = 0.02  # a push's first 20 ms: frames still on their way from before it are not judged


class MotorLatches:
    def __init__(self, names: list[str], options, m_per_count: float, period_s: float,
                 stale_after_cycles: int) -> None:  # noqa: ANN001 - options: a MotorBoardOptions
        self.names, self.options, self.period_s = names, options, period_s
        self.stale_after_cycles = stale_after_cycles
        self.m_per_count = m_per_count
        n = len(names)
        self.reasons: list[str | None] = [None] * n
        self.latched = np.zeros(n, dtype=bool)  # kept with reasons: read several times a cycle
        self._pushing_s = np.zeros(n)
        self._moved_m = np.zeros(n)
        self._over_current_s = np.zeros(n)
        self._counts_then = np.full(n, np.nan)  # the encoder at its previous status frame
        self._cycle_then = np.zeros(n)
        self._since_drive = np.zeros(n)  # encoder counts moved (signed) since the last check_drive
        self._omega_then = np.zeros(n)  # omega at the previous status frame
        self._push_sign = np.zeros(n)  # the sign of the last duty that drove (0: not driving)
        self._net_m = np.zeros(n)  # encoder motion (signed, metres) since that push began
        self._push_s = np.zeros(n)  # how long that push has lasted
        self.latch_count = 0  # latches so far (health)

    def latch(self, k: int, reason: str) -> None:
        """Motor k gets duty 0 until cleared; the first reason is the one kept and reported."""
        if self.reasons[k] is None:
            self.reasons[k] = reason
            self.latched[k] = True
            self.latch_count += 1
            log.error("motor of %s %s: latched at duty 0 until clear_fault", self.names[k], reason)

    def rejected(self, k: int, why: str) -> None:
        self.latch(k, f"sent a status frame myod rejects ({why})")

    def check_readings(self, cycle: int, seen: np.ndarray, counts: np.ndarray, omega: np.ndarray,
                       where: np.ndarray, excursion: tuple[float, float]) -> None:
        """After a drain: ``seen`` (2, n) the cycle of each kind's newest frame, ``counts`` and ``omega``
        the newest encoder values, ``where`` the length in calibrated units (l, unclipped)."""
        o = self.options
        silent = (cycle - seen).max(axis=0)
        for k in np.flatnonzero(silent > self.stale_after_cycles):
            self.latch(int(k), f"sends no status for {int(silent[k])} cycles (a silent board)")
        new = seen[0] == cycle
        # Frames can come late and in bursts (a loaded host, a TCP link): the motion since the previous
        # frame is judged over at least JUMP_WINDOW_S, so only what no motor can do in that time latches.
        elapsed = np.maximum((cycle - self._cycle_then) * self.period_s, JUMP_WINDOW_S)
        step_m = np.abs(counts - self._counts_then) * self.m_per_count
        allowed_m = 2.0 * o.max_tendon_speed_m_s * elapsed
        for k in np.flatnonzero(new & (step_m > allowed_m)):  # NaN (no previous frame) compares False
            self.latch(int(k), f"reports an encoder jump of {step_m[k] * 1e3:.1f} mm in {elapsed[k] * 1e3:.0f} ms (at most "
                               f"{o.max_tendon_speed_m_s:g} m/s is possible)")
        speed = np.abs(omega) * 1000.0 * self.m_per_count
        for k in np.flatnonzero(~(speed <= 2.0 * o.max_tendon_speed_m_s)):
            self.latch(int(k), f"reports omega {omega[k]:g} counts/ms, {speed[k]:.2f} m/s of tendon (at most "
                               f"{o.max_tendon_speed_m_s:g} m/s is possible)")
        low, high = excursion
        for k in np.flatnonzero(~((where >= low) & (where <= high))):
            self.latch(int(k), f"reports a length l = {where[k]:+.2f}, far outside the calibrated range")
        self._moved_m += np.where(new & np.isfinite(step_m), step_m, 0.0)
        # A motor coasting on after its duty changed sign slows down (its winding brakes it); one running
        # away from its duty does not: only the motion of a motor not slowing by a tenth counts.
        slowing = np.abs(omega) < 0.9 * np.abs(self._omega_then)
        self._since_drive += np.where(new & np.isfinite(step_m) & ~slowing, counts - self._counts_then, 0.0)
        self._omega_then = np.where(new, omega, self._omega_then)
        self._counts_then = np.where(new, counts, self._counts_then)
        self._cycle_then = np.where(new, cycle, self._cycle_then)

    def check_springs(self, fraction: np.ndarray) -> None:
        """``fraction``: each spring's reading (signed, unclipped) as a fraction of its full scale."""
        for k in np.flatnonzero(~((fraction >= -SPRING_BELOW_ZERO) & (fraction <= 1.0 + SPRING_ABOVE_FULL))):
            self.latch(int(k), f"reads its spring at {100 * fraction[k]:+.0f} % of full scale, where no spring can be: "
                               "its zero or its sign is not what the config says (motor_board.spring_offset_ticks, "
                               "spring_sign; myod check-wiring measures them)")

    def check_drive(self, duty: np.ndarray, current_ma: np.ndarray, runaway: bool = True) -> None:
        """After the duty of this cycle is decided: the stall, runaway and over-current rules. ``runaway``
        False: an open-loop probe of the signs (``myod check-wiring``), where a motor counting against its
        duty is what is being measured and nothing closes a loop on it."""
        o, dt = self.options, self.period_s
        # Time driven since the encoder last moved: a pause in the driving (the tension floor or ceiling
        # holding the duty at 0 for a cycle) does not start it over; only motion does.
        pushing = (np.abs(duty) >= o.stall_duty) | (np.abs(current_ma) >= o.stall_current_ma)
        moving = self._moved_m > o.stall_motion_m
        self._pushing_s = np.where(moving, 0.0, self._pushing_s + np.where(pushing, dt, 0.0))
        self._moved_m = np.where(moving, 0.0, self._moved_m)
        for k in np.flatnonzero(self._pushing_s >= o.stall_s - 1e-9):
            self.latch(int(k), f"does not move when driven for {o.stall_s:g} s (stalled, unplugged or its encoder "
                               "frozen)")
        # The motion since the last cycle answers the duty sent then: against it, beyond what counts as
        # moving, is a motor running away from its loop.
        # Frames that left the board before the push could act (RUNAWAY_GRACE_S: a bus or an adapter
        # that delivers late, in bursts) are not held against it.
        judged = (self._push_sign != 0) & (self._push_s > RUNAWAY_GRACE_S - 1e-9)
        self._net_m = np.where(judged, self._net_m + self._since_drive * self.m_per_count, 0.0)
        self._since_drive[:] = 0.0
        for k in np.flatnonzero((self._net_m * self._push_sign < -o.stall_motion_m) & runaway):
            self.latch(int(k), f"moves against its duty ({abs(self._net_m[k]) * 1e3:.1f} mm of encoder the other "
                               "way): motor leads or encoder reversed, its position loop would run away")
        push = np.where(np.abs(duty) >= o.stall_duty, np.sign(duty), 0.0)
        same = push == self._push_sign
        self._net_m = np.where(same, self._net_m, 0.0)  # a new push starts over
        self._push_s = np.where(same & (push != 0), self._push_s + dt, 0.0)
        self._push_sign = push
        over = np.abs(current_ma) >= o.over_current_ma
        self._over_current_s = np.where(over, self._over_current_s + dt, 0.0)
        for k in np.flatnonzero(self._over_current_s >= o.over_current_s - 1e-9):
            self.latch(int(k), f"draws {abs(current_ma[k]):.0f} mA for {o.over_current_s:g} s (over-current)")

    def reframe(self) -> None:
        """The encoder is seen through other signs from now on (``rewire``): what it did before is not
        compared with what it does next (a sign flipped is no encoder jump, and no push against its duty)."""
        self._counts_then[:] = np.nan
        self._omega_then[:] = 0.0
        self._since_drive[:] = 0.0
        self._net_m[:] = 0.0

    def faults(self) -> list[str]:
        return [f"motor of {self.names[k]} {reason}: duty 0 until clear_fault" for k, reason in enumerate(self.reasons)
                if reason is not None]

    def clear(self) -> None:
        """The operator cleared: every motor may be driven again; the rules start over."""
        self.reasons = [None] * len(self.names)
        self.latched[:] = False
        self._pushing_s[:] = 0.0
        self._moved_m[:] = 0.0
        self._over_current_s[:] = 0.0
        self._since_drive[:] = 0.0
        self._push_sign[:] = 0.0
        self._net_m[:] = 0.0
        self._push_s[:] = 0.0
