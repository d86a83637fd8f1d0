import math
import threading

import pytest

from insmapper_ros.errors import ConfigError
from insmapper_ros.online.stats import Counters, LatencyStats, RateMeter

S = 1_000_000_000


def test_latency_percentiles_nearest_rank():
    stats = LatencyStats(window=100)
    for v in range(1, 101):
        stats.add_ms(float(v))
    s = stats.summary()
    assert s.count == 100
    assert s.p50_ms == 50.0
    assert s.p95_ms == 95.0
    assert s.max_ms == 100.0
    assert s.mean_ms == pytest.approx(50.5)


def test_latency_window_keeps_newest():
    stats = LatencyStats(window=3)
    for v in (100.0, 1.0, 2.0, 3.0):
        stats.add_ms(v)
    assert stats.summary().max_ms == 3.0
    assert stats.summary().count == 3


def test_latency_empty_and_invalid():
    s = LatencyStats().summary()
    assert s.count == 0 and math.isnan(s.p50_ms)
    with pytest.raises(ValueError, match='nan'):
        LatencyStats().add_ms(float('nan'))
    with pytest.raises(ConfigError, match='window'):
        LatencyStats(window=0)


def test_rate_meter_measures_rate_and_forgets_old_events():
    meter = RateMeter(window_s=2.0)
    for i in range(13):  # 12 Hz for 1 s
        meter.tick(i * S // 12)
    assert meter.rate_hz(S) == pytest.approx(12.0)
    assert meter.total == 13
    assert meter.rate_hz(10 * S) == 0.0
    assert meter.total == 13


def test_rate_meter_single_event_and_bad_window():
    meter = RateMeter(window_s=4.0)
    meter.tick(0)
    assert meter.rate_hz(S) == pytest.approx(0.25)
    assert meter.last_ns() == 0
    with pytest.raises(ConfigError):
        RateMeter(window_s=0.0)


def test_counters_threads():
    counters = Counters()

    def work():
        for _ in range(1000):
            counters.inc('decode_error/cam_front')

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counters.get('decode_error/cam_front') == 4000
    assert counters.get('never') == 0
    counters.inc('a', 2)
    assert list(counters.snapshot()) == ['a', 'decode_error/cam_front']
