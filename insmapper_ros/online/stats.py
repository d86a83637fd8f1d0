"""Rolling latency, rate and counter statistics for the node's diagnostics.

ROS-free and clock-agnostic: callers pass times in ns on any monotonic clock. Thread-safe, since
the subscription callbacks, the worker and the diagnostics timer all touch them.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass

from insmapper_ros.errors import ConfigError


@dataclass(frozen=True)
class LatencySummary:
    """Summary of a latency window, in milliseconds (NaN when the window is empty).

    Attributes:
        count: samples in the window.
        p50_ms: median.
        p95_ms: 95th percentile (nearest rank).
        max_ms: largest sample.
        mean_ms: mean.
    """

    count: int
    p50_ms: float
    p95_ms: float
    max_ms: float
    mean_ms: float


def _nearest_rank(sorted_values: list[float], q: float) -> float:
    """Nearest-rank percentile ``q`` in [0, 100] of a non-empty sorted list."""
    rank = max(1, math.ceil(q / 100.0 * len(sorted_values)))
    return sorted_values[rank - 1]


class LatencyStats:
    """The last ``window`` latency samples.

    Args:
        window: samples kept.
    """

    def __init__(self, window: int = 200) -> None:
        if window < 1:
            raise ConfigError(f'latency window must be >= 1, got {window!r}')
        self._samples: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()

    def add_ms(self, latency_ms: float) -> None:
        """Add one sample in ms; a non-finite or negative sample raises ValueError."""
        if not math.isfinite(latency_ms) or latency_ms < 0.0:
            raise ValueError(f'latency must be finite and >= 0 ms, got {latency_ms!r}')
        with self._lock:
            self._samples.append(float(latency_ms))

    def summary(self) -> LatencySummary:
        """Percentiles of the current window."""
        with self._lock:
            values = sorted(self._samples)
        if not values:
            nan = float('nan')
            return LatencySummary(0, nan, nan, nan, nan)
        return LatencySummary(
            count=len(values),
            p50_ms=_nearest_rank(values, 50.0),
            p95_ms=_nearest_rank(values, 95.0),
            max_ms=values[-1],
            mean_ms=sum(values) / len(values),
        )


class RateMeter:
    """Event rate over a sliding time window.

    Args:
        window_s: length of the window in seconds.
    """

    def __init__(self, window_s: float = 5.0) -> None:
        if not window_s > 0.0:
            raise ConfigError(f'rate window must be > 0 s, got {window_s!r}')
        self._window_ns = round(window_s * 1e9)
        self._times: deque[int] = deque()
        self._lock = threading.Lock()
        self.total = 0

    def tick(self, now_ns: int) -> None:
        """Record one event at ``now_ns``."""
        with self._lock:
            self._times.append(now_ns)
            self.total += 1
            self._trim(now_ns)

    def rate_hz(self, now_ns: int) -> float:
        """Events per second in the window ending at ``now_ns``.

        With two or more events the rate is measured between the first and last event in the
        window (so a short burst reads its true rate); with fewer it is 0 or 1 / window.
        """
        with self._lock:
            self._trim(now_ns)
            n = len(self._times)
            if n == 0:
                return 0.0
            if n == 1:
                return 1e9 / self._window_ns
            span = self._times[-1] - self._times[0]
            return (n - 1) * 1e9 / span if span > 0 else float(n) * 1e9 / self._window_ns

    def last_ns(self) -> int | None:
        """Time of the last event, or None."""
        with self._lock:
            return self._times[-1] if self._times else None

    def _trim(self, now_ns: int) -> None:
        while self._times and self._times[0] < now_ns - self._window_ns:
            self._times.popleft()


class Counters:
    """Named integer counters, e.g. ``decode_error/cam_front``."""

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def inc(self, name: str, by: int = 1) -> int:
        """Add ``by`` to counter ``name``; return the new value."""
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + by
            return self._counts[name]

    def get(self, name: str) -> int:
        """Value of ``name`` (0 if never incremented)."""
        with self._lock:
            return self._counts.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        """A sorted copy of all counters."""
        with self._lock:
            return dict(sorted(self._counts.items()))
