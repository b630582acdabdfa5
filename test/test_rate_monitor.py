"""RateMonitor: the input rate against the rate the worker can complete maps, on a fake clock."""
import pytest

from fastmap_ros.completion.rate_monitor import HORIZON_S, RateMonitor


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_a_fast_stream_on_a_slow_worker_is_behind():
    clock = Clock()
    m = RateMonitor(clock=clock)
    assert m.input_hz is None and m.capacity_hz is None and not m.behind
    assert m.describe() == 'no map completed yet'
    for _ in range(20):  # 10 maps/s, each taking 0.125 s: 8 maps/s at most
        m.arrived()
        m.completed(0.125)
        clock.t += 0.1
    assert m.input_hz == pytest.approx(10.0) and m.capacity_hz == pytest.approx(8.0)
    assert m.behind
    line = m.describe()
    assert line.startswith('cannot keep up') and '10.0/s' in line and '8.0 maps/s' in line


def test_a_worker_that_keeps_up_or_a_stream_that_stopped_is_not_behind():
    clock = Clock()
    m = RateMonitor(clock=clock)
    for _ in range(20):  # 10 maps/s, 0.08 s each: 12.5 maps/s at most
        m.arrived()
        m.completed(0.08)
        clock.t += 0.1
    assert not m.behind and 'cannot' not in m.describe()
    for _ in range(20):
        m.completed(0.5)  # now slow, but the stream has stopped
    clock.t += HORIZON_S + 1
    assert m.input_hz is None and not m.behind
    assert m.describe() == 'completes at most 2.0 maps/s'


def test_a_short_burst_is_not_a_rate_the_node_falls_behind_on():
    clock = Clock()
    m = RateMonitor(clock=clock)
    for _ in range(3):  # three maps in 0.3 s on a worker that needs 0.3 s a map
        m.arrived()
        clock.t += 0.1
    m.completed(0.3)
    assert m.input_hz > m.capacity_hz and not m.behind


def test_the_rate_comes_from_the_recent_arrivals_only():
    clock = Clock()
    m = RateMonitor(clock=clock)
    for _ in range(5):  # a burst long ago
        m.arrived()
        clock.t += 0.01
    clock.t += HORIZON_S + 1
    for _ in range(4):  # now 2 maps/s
        m.arrived()
        clock.t += 0.5
    assert m.input_hz == pytest.approx(2.0)
