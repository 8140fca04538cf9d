"""Clocks the bench runs on: the wall clock, and a scaled clock shared by a simulated bench.

Design: every simulated instrument and the procedure that drives it read time from one clock
object. :class:`SimClock` is the wall clock scaled by ``speed`` (simulated seconds per real second),
so threads, time-outs and sleeps keep working unchanged and a 120 s quench at ``speed=40`` takes
3 s of real time. Simulated instruments compute their outputs lazily, when they are read, for the
simulated time that has passed; nothing ticks in the background. All times are seconds.
"""

from __future__ import annotations

import math
import time


class WallClock:
    """Real time (``time.monotonic``), for the real bench."""

    speed = 1.0

    def now(self) -> float:
        """Seconds on a monotonic clock."""
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimClock(WallClock):
    """Simulated time = ``speed`` × real time elapsed since construction (s)."""

    def __init__(self, speed: float = 1.0):
        if not isinstance(speed, (int, float)) or math.isnan(speed) or not 0 < speed <= 1000:
            raise ValueError(f"clock speed={speed!r}: must be a number in (0, 1000] (simulated s per real s)")
        self.speed = float(speed)
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds / self.speed)
