"""A simulated robot on a true floor (numpy, scipy): perfect perception within SENSE_M along
unobstructed rays (floor cells let rays through; walls and objects stop them and are seen), moves
of up to REPLAN_M along the shortest path over cells not known to be blocked, and a path budget.
navbench's agent and the exploration states (fastmap_ros.worlds.exploration) are this robot."""
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from msg_adapters import layers_to_labels

from fastmap_ros.worlds.paths import geodesic, SQRT2

RES = 0.05
SENSE_M, SUCCESS_M, BUDGET_M, REPLAN_M = 2.5, 1.0, 50.0, 2.0
# a navigator's goal tolerance: a pose that is not free in truth is reached this near (nav2's default
# xy_goal_tolerance is 0.25 m)
GOAL_TOLERANCE_CELLS = 5
NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


class World:
    """One true floor: navigable cells (the floor layer with its single-cell holes closed, minus
    objects), the true label grid, and ray offsets for perception."""

    def __init__(self, name: str, layers: np.ndarray):
        layers = np.asarray(layers, bool)
        self.name = name
        objects = layers[1:].any(0)
        floor = ndimage.binary_closing(layers[0], np.ones((3, 3), bool), border_value=0) | layers[0]
        self.navigable = floor & ~objects
        clean = layers.copy()
        clean[0] = self.navigable
        self.labels = layers_to_labels(clean.astype(np.float32)).astype(np.int8)
        parts, count = ndimage.label(self.navigable, np.ones((3, 3)))
        sizes = np.bincount(parts.ravel())
        sizes[0] = 0
        self.main = parts == int(sizes.argmax()) if count else np.zeros_like(self.navigable)
        self.layers = layers
        self._success = {}

    @property
    def shape(self):
        return self.navigable.shape

    def goal_cells(self, goal: int) -> np.ndarray:
        return self.labels == 1 + goal

    def success_region(self, goal: int) -> np.ndarray:
        """Navigable cells within SUCCESS_M of a cell of the goal category."""
        return self._goal_fields(goal)[0]

    def success_field(self, goal: int) -> np.ndarray:
        """Geodesic distance (m) over navigable cells to the success region of a goal."""
        return self._goal_fields(goal)[1]

    def _goal_fields(self, goal):
        if goal not in self._success:
            near = ndimage.distance_transform_edt(~self.goal_cells(goal)) * RES <= SUCCESS_M
            near &= self.navigable
            self._success[goal] = near, geodesic(self.navigable, near) * RES
        return self._success[goal]


def _ray_offsets(radius_cells: float, count: int = 720) -> np.ndarray:
    """(count, steps, 2) int cell offsets along rays, half-cell steps out to the radius."""
    angles = np.linspace(0, 2 * np.pi, count, endpoint=False)
    steps = np.arange(1, int(2 * radius_cells) + 1) * 0.5
    dy = np.rint(np.sin(angles)[:, None] * steps[None]).astype(np.int64)
    dx = np.rint(np.cos(angles)[:, None] * steps[None]).astype(np.int64)
    return np.stack([dy, dx], -1)


RAYS = _ray_offsets(SENSE_M / RES)
_RAYS = {SENSE_M: RAYS}


def rays(sense_m: float) -> np.ndarray:
    """The ray offsets of a sensor of range sense_m (made once per range)."""
    if sense_m not in _RAYS:
        _RAYS[sense_m] = _ray_offsets(sense_m / RES)
    return _RAYS[sense_m]


@dataclass
class Episode:
    world: int
    goal: object  # goal layer index, or None: exploration with no goal (no success, only the budget)
    start: tuple
    optimal_m: float = 0.0


@dataclass
class Agent:
    world: World
    episode: Episode
    pos: tuple = None
    observed: np.ndarray = None
    travelled: float = 0.0
    path: list = field(default_factory=list)
    done: bool = False
    success: bool = False
    plans: int = 0
    target: tuple = None  # the frontier pose (row, col) it was sent to last: the goal pose's commitment
    stood: list = field(default_factory=list)  # (row, col) where it stood at each plan
    spent: list = field(default_factory=list)  # the frontier poses (row, col) it was sent to and reached
    seen_target: tuple = None  # the seen-goal pose (row, col) it was sent to last
    refuted: list = field(default_factory=list)  # the seen-goal poses it reached without success
    stuck: int = 0  # plans in a row that did not move it
    blocked: list = field(default_factory=list)  # exploring poses a plan did not move it towards
    own_cell_poses: int = 0  # exploring poses it was sent to while standing on them (should stay 0)
    budget_m: float = BUDGET_M
    sense_m: float = SENSE_M
    # how it perceives what it sees: a worlds.perception_noise.PerceivedFloor of the world's labels
    # (misses, confusions, false positives, wall holes, drift by the plan a cell was first seen at), or
    # None: perfectly. Moves and success always follow the true floor.
    perceived: object = None

    def __post_init__(self):
        self.pos = tuple(self.episode.start)
        self.observed = np.zeros(self.world.shape, bool)
        self.first_seen = np.full(self.world.shape, -1, np.int32)  # the plan each cell was first seen at
        self.path = [self.pos]
        self.observe()

    def observe(self):
        H, W = self.world.shape
        cells = rays(self.sense_m) + np.array(self.pos)
        inside = (cells[..., 0] >= 0) & (cells[..., 0] < H) & (cells[..., 1] >= 0) & (cells[..., 1] < W)
        cy, cx = np.clip(cells[..., 0], 0, H - 1), np.clip(cells[..., 1], 0, W - 1)
        through = self.world.navigable[cy, cx] & inside
        # a ray sees every cell up to and including the first that stops it
        stopped_before = np.cumsum(~through, axis=1) - ~through
        seen = inside & (stopped_before == 0)
        ys, xs = np.append(cy[seen], self.pos[0]), np.append(cx[seen], self.pos[1])
        self.observed[ys, xs] = True
        fresh = self.first_seen[ys, xs] < 0  # only the cells in view: this runs at every step
        self.first_seen[ys[fresh], xs[fresh]] = self.plans
        if self.episode.goal is not None and self.world.success_region(self.episode.goal)[self.pos]:
            self.done = self.success = True

    def partial_labels(self) -> np.ndarray:
        """The map the robot has made: int8 labels, -1 where not seen (or, perceived, a wall that
        returned nothing)."""
        if self.perceived is not None:
            return self.perceived.noisy_labels_first_seen(self.first_seen)
        return np.where(self.observed, self.world.labels, -1).astype(np.int8)

    def move_to(self, target):
        """Up to REPLAN_M along the shortest path over cells not known to be blocked, observing on
        the way; stops early at success, the budget, or a newly seen obstacle on its way."""
        passable = ~self.observed | self.world.navigable
        goal = np.zeros_like(passable)
        goal[target] = True
        if not passable[target]:  # a pose off the true floor (a drifted or smeared map): as near as it gets
            goal = ndimage.binary_dilation(goal, np.ones((3, 3), bool), GOAL_TOLERANCE_CELLS) & passable
        field_ = geodesic(passable, goal)
        moved = 0.0
        H, W = self.world.shape
        while not self.done and moved < REPLAN_M and not goal[self.pos]:
            y, x = self.pos
            best, step = None, None
            for dy, dx in NEIGHBOURS:
                ny, nx = y + dy, x + dx
                if 0 <= ny < H and 0 <= nx < W and field_[ny, nx] < field_[y, x] and \
                        (best is None or field_[ny, nx] < field_[best]):
                    best, step = (ny, nx), SQRT2 if dy and dx else 1.0
            if best is None:
                break
            if not self.world.navigable[best]:  # bumped into what it had not seen: plan again
                self.observed[best] = True
                break
            self.pos = best
            self.path.append(best)
            self.travelled += step * RES
            moved += step * RES
            self.observe()
            if self.travelled >= self.budget_m:
                self.done = True
        return moved
