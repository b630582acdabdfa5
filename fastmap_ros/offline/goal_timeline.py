"""The goal in force at each log time of a bag, from its goal messages."""
import bisect


class GoalTimeline:
    """The goal in force at any log time: the last valid goal logged at or before it."""

    def __init__(self, initial=()):
        self.initial = tuple(initial)
        self.times, self.goals = [], []

    def add(self, log_time: int, goals):
        index = bisect.bisect_right(self.times, log_time)
        self.times.insert(index, log_time)
        self.goals.insert(index, tuple(goals))

    def at(self, log_time: int) -> tuple:
        index = bisect.bisect_right(self.times, log_time)
        return self.goals[index - 1] if index else self.initial
