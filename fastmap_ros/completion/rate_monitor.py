"""Whether a completer keeps up with its input: the rate maps arrive at against the rate it can
complete them (ROS-free). The node reports both in its diagnostics and warns when it falls behind,
so a user on a slower CPU learns at what rate it can serve instead of silently losing maps."""
import time
from collections import deque

HORIZON_S = 5.0  # arrivals this recent give the input rate
MIN_ARRIVALS = 3  # fewer recent arrivals: no input rate (a single map, or a stream that stopped)
SUSTAINED = 10  # behind only with this many recent arrivals: a short burst is not a rate
MARGIN = 1.05  # behind: maps arrive more than 5% faster than they can be completed


class RateMonitor:
    """Arrivals and completion times of the last `window` maps."""

    def __init__(self, window: int = 20, clock=time.monotonic):
        self._clock = clock
        self._arrivals = deque(maxlen=window)
        self._busy = deque(maxlen=window)

    def arrived(self):
        """A map arrived now."""
        self._arrivals.append(self._clock())

    def completed(self, busy_s: float):
        """A map was completed (and its outputs published) in busy_s seconds of the worker."""
        self._busy.append(float(busy_s))

    @property
    def input_hz(self):
        """Maps a second over the arrivals of the last HORIZON_S seconds; None with too few of them."""
        now = self._clock()
        recent = [t for t in self._arrivals if now - t <= HORIZON_S]
        if len(recent) < MIN_ARRIVALS or recent[-1] <= recent[0]:
            return None
        return (len(recent) - 1) / (recent[-1] - recent[0])

    @property
    def capacity_hz(self):
        """The most maps a second the worker completes, from its mean time per map; None before the first."""
        if not self._busy:
            return None
        mean = sum(self._busy) / len(self._busy)
        return 1.0 / mean if mean > 0 else None

    @property
    def behind(self) -> bool:
        """Maps arrive faster than they can be completed (so the older ones are dropped)."""
        rate, capacity = self.input_hz, self.capacity_hz
        now = self._clock()
        sustained = sum(1 for t in self._arrivals if now - t <= HORIZON_S) >= SUSTAINED
        return sustained and rate is not None and capacity is not None and rate > MARGIN * capacity

    def describe(self) -> str:
        """One line for a log or a diagnostics message."""
        rate, capacity = self.input_hz, self.capacity_hz
        if capacity is None:
            return 'no map completed yet'
        line = f'completes at most {capacity:.1f} maps/s'
        if rate is not None:
            line = f'maps arrive at {rate:.1f}/s, {line}'
        if self.behind:
            line = f'cannot keep up: {line}; the older maps are dropped'
        return line
