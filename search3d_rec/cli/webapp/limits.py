"""Per-client rate limit of the page's questions: a token bucket (burst `capacity`, `rate` per second).

The clock is injected, so tests step time instead of sleeping."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

MAX_CLIENTS = 1024  # buckets kept; the oldest are forgotten beyond that


class RateLimiter:
    def __init__(self, rate: float = 4.0, capacity: int = 12, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.capacity, self.clock = float(rate), float(capacity), clock
        self._buckets: dict[str, tuple[float, float]] = {}  # client -> (tokens, time)
        self._lock = threading.Lock()

    def allow(self, client: str) -> tuple[bool, float]:
        """(allowed, seconds until the next question would be) for one question of `client`."""
        now = self.clock()
        with self._lock:
            tokens, then = self._buckets.pop(client, (self.capacity, now))
            tokens = min(self.capacity, tokens + (now - then) * self.rate)
            allowed = tokens >= 1.0
            if allowed:
                tokens -= 1.0
            self._buckets[client] = (tokens, now)  # re-inserted: the dict's order is last use
            while len(self._buckets) > MAX_CLIENTS:
                self._buckets.pop(next(iter(self._buckets)))
        return allowed, 0.0 if allowed else (1.0 - tokens) / self.rate
