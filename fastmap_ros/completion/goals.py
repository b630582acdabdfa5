"""Goal strings -> goal layer indices (ROS-free).

A goal string names one or more goal categories separated by commas, e.g. ``"chair"`` or
``"Potted Plant, tv"``. Names are case, space, underscore and hyphen insensitive. An empty (or
all-whitespace) string means no goal: the map is completed unconditionally. Layer 0 (floor) is
not a goal category.
"""
from fastmap_ros.model.layers import LAYER_NAMES, normalize_name

MAX_GOAL_CHARS = 256
_ALLOWED_WHITESPACE = frozenset(' \t\r\n')


class GoalError(ValueError):
    """A goal string that names no valid goal category."""


def goal_names(layer_names=LAYER_NAMES) -> list:
    """The valid goal category names: every layer but the first (floor)."""
    return list(layer_names[1:])


def parse_goal(text, layer_names=LAYER_NAMES) -> list:
    """-> goal layer indices (1..len(layer_names)-1), duplicates removed keeping order; [] = no goal.

    Raises GoalError for unknown names, floor, non-strings, over-long or non-printable input."""
    valid = ', '.join(goal_names(layer_names))
    if not isinstance(text, str):
        raise GoalError(f'goal must be a string, got {type(text).__name__}')
    if len(text) > MAX_GOAL_CHARS:
        raise GoalError(f'goal string is {len(text)} characters long (at most {MAX_GOAL_CHARS})')
    if any(not (ch.isprintable() or ch in _ALLOWED_WHITESPACE) for ch in text):
        raise GoalError('goal string contains non-printable characters')
    lookup = {normalize_name(name): index for index, name in enumerate(layer_names)}
    goals = []
    for part in text.split(','):
        if not part.strip():
            continue  # "" and trailing commas name nothing
        index = lookup.get(normalize_name(part.strip()))
        if index is None:
            raise GoalError(f'unknown goal {part.strip()!r}; valid goals: {valid}')
        if index == 0:
            raise GoalError(f'{layer_names[0]!r} is not a goal category; valid goals: {valid}')
        if index not in goals:
            goals.append(index)
    return goals


def format_goal(goals, layer_names=LAYER_NAMES) -> str:
    """Goal indices back to a readable string ('' = no goal)."""
    return ', '.join(layer_names[g] for g in goals)
