"""Reconnection with exponential back-off and a deadline, for the serial links (pure).

Both device links (``stage_link.StageWorker``, ``ft_reader.SensorReader``) reopen a lost
port the same way: wait ``initial_s``, doubling up to ``max_s``, and give up once the next
wait would end more than ``give_up_s`` after the first failure.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Backoff:
    """The waits between connection attempts of one outage."""

    def __init__(self, initial_s: float, max_s: float, give_up_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._delay_s = initial_s
        self._max_s = max_s
        self._give_up_s = give_up_s
        self._clock = clock
        self._started = clock()
        self.failures = 0

    @property
    def waited_s(self) -> float:
        """Seconds since the outage began."""
        return self._clock() - self._started

    def next_wait(self) -> float | None:
        """After a failed attempt: how long to wait before the next one, or None to give up
        (the wait would end past the deadline)."""
        self.failures += 1
        if self.waited_s + self._delay_s > self._give_up_s:
            return None
        delay = self._delay_s
        self._delay_s = min(self._delay_s * 2, self._max_s)
        return delay
