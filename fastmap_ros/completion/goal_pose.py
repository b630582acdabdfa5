"""Where a robot should go next to find the goal, from a completed map (ROS-free, numpy and scipy).

Inputs, all (H, W) in one grid geometry: the observed mask, the completed label grid (label 1 =
floor: the cells a path may use, observed or predicted; -1 cells, as in a partial map, are never
free), the goal likelihood in 0..1 and the goal layers. Output (GoalPlan): the goal pose and the
ranked candidates, each a grid cell with a heading (radians, counter-clockwise from the +column axis
towards +row) facing the expected goal.

- A goal cell already observed: the pose is a free observed cell within approach_m (by path) of it,
  the nearest by path from the robot when its cell is given (else the nearest to the goal), facing it.
- Else frontiers: observed free cells next to unobserved ones, grouped 8-connected. Each frontier
  cell's gain (gain_stat) is the chance that the goal lies in the unobserved space behind its
  frontier ('region', the default), or the highest ('max') or mean ('mean') likelihood of the
  unobserved cells within radius_m; its score is gain_m * gain - path length in metres (shortest
  8-connected path over free cells from the robot).
  A frontier's candidate is its best-scoring cell; candidates are ranked by score. Given the cell
  of the pose the robot was sent to last (previous), a candidate within COMMIT_RADIUS_M of it gets
  commit_m metres more, so that the robot keeps its way unless another frontier is clearly better.
- The likelihood's weight wears down with the search. gain_m (and goal_dist) fall linearly with the
  robot's track while looking for one goal (through the visited cells, track_length), to 0 at
  guided_m, where the frontiers are ranked by path alone, as nearest-frontier exploration ranks
  them: a likelihood that has not led to the goal after a long search is wrong about this home, and
  its detours cost the remaining budget, where a sweep of what is left finds the goal sooner
  (chosen on val, docs/EVALUATION.md "The likelihood's weight worn down by the search").
- Without a robot cell the path lengths are measured from the most likely goal region (the
  unobserved cells at half the peak likelihood or more around the peak): the pose is that region's
  reachable border.
- Last resorts, before "nowhere to go": a seen goal with no free cell within approach_m of it by path
  gets the reachable cell nearest to it (within 2 approach_m); with no frontier of min_frontier
  cells, the smaller frontiers; with none at all, the reachable cell next to unseen space behind
  objects (where a goal can hide from every ray), the likeliest first.
- A pose must reveal something. While looking for one goal, a frontier or closer-look pose is
  dropped within SPENT_RADIUS_M of an exploring pose the robot was sent to and reached (spent):
  standing there, facing it, did not show what lies behind (furniture, an object's corner hides it
  from every ray), so going back would not either; and within VISITED_RADIUS_M of a cell the robot
  stood on (visited, which the node and navbench give with the robot's own cell), so the robot is
  never sent to where it stands. With every candidate dropped the plan is empty and says why
  (GoalPlan.reason). Without that memory (nearest-frontier exploration) every frontier counts.
- A seen goal that is not there is dropped. A robot that reached a `seen` pose and still looks (its
  navigator would have ended the search at a true goal) found a false positive of its perception:
  the goal cells connected to those within REFUTED_RADIUS_M of such a pose (refuted) are not the
  goal any more, and exploration goes on. Every policy gets this memory, nearest frontier included.

The node (fastmap_ros.ros) and `python -m fastmap_ros navbench` both plan through plan_goal().
"""
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from fastmap_ros import settings
from fastmap_ros.worlds.paths import frontier_cells, geodesic, SQRT2

FLOOR = 1  # label value of the floor layer (layer 0)
# the area (m^2) within 0.5 m of one goal object, roughly: a chair's is about 2, a bed's about 7;
# a region whose likelihood sums to this holds the goal with chance 1 - 1/e
GOAL_AREA_M2 = 2.0
COMMIT_RADIUS_M = 3.0  # a candidate this near the previous pose continues the robot's way
# a candidate this near an exploring pose the robot reached is spent: its unseen side is hidden from there
# (chosen on val: 0.5 m lost a Gibson val episode out of 30, docs/EVALUATION.md)
SPENT_RADIUS_M = 0.25
VISITED_RADIUS_M = 0.25  # ... and this near a cell the robot stood on: it stands there already
# goal cells this near a seen-goal pose the robot reached without finding the goal (and the goal cells
# connected to them) are a false positive: the success distance of Habitat's ObjectNav
REFUTED_RADIUS_M = 1.0
# the robot's track counts a move once it reaches this from the last counted position: localisation
# jitter of a few centimetres per pose, summed over minutes of standing, would wear the guidance down
TRACK_STEP_M = 0.25
NOTHING_TO_REVEAL = 'nothing left to reveal'
NO_FRONTIER = 'no reachable frontier'


@dataclass(frozen=True)
class ScoreWeights:
    # defaults: fastmap_ros.settings (goal_gain_m, goal_gain_radius_m, goal_path_weight, goal_gain_stat)
    gain_m: float = settings.default('goal_gain_m')  # metres of path a gain of 1 is worth; 0: nearest frontier
    radius_m: float = settings.default('goal_gain_radius_m')  # a frontier's gain: unobserved cells this near
    goal_dist: float = settings.default('goal_path_weight')  # weight of the path on to the likely goal region
    gain_stat: str = settings.default('goal_gain_stat')  # 'max' or 'mean' likelihood of the unobserved cells near
    commit_m: float = settings.default('goal_commit_m')  # metres a candidate near the previous pose is worth
    guided_m: float = settings.default('goal_guided_track_m')  # track (m) over which gain_m falls to 0
    approach_m: float = 0.5  # a seen goal: the pose lies within this distance of it
    min_frontier: int = 3  # frontiers of fewer cells are ignored
    max_candidates: int = 20  # ranked candidates returned

    def with_settings(self, values: dict) -> 'ScoreWeights':
        """These weights with the score settings among values (setting name -> value) applied."""
        return replace(self, **{f: values[name] for name, f in SETTING_FIELDS.items() if name in values})


# the settings (fastmap_ros.settings) the score reads, and the ScoreWeights field each one sets
SETTING_FIELDS = {'goal_gain_m': 'gain_m', 'goal_gain_radius_m': 'radius_m', 'goal_path_weight': 'goal_dist',
                  'goal_gain_stat': 'gain_stat', 'goal_commit_m': 'commit_m', 'goal_guided_track_m': 'guided_m'}


@dataclass
class Candidate:
    row: int
    col: int
    yaw: float  # heading in the grid (radians from +col towards +row), facing the expected goal
    score: float
    gain: float  # 0..1
    distance_m: float  # path length from the robot (or the likely goal region); inf: unknown


@dataclass
class GoalPlan:
    pose: object = None  # the best Candidate, None: nowhere to go (no goal, nothing reachable)
    candidates: list = field(default_factory=list)  # frontier candidates, best first
    goal_seen: bool = False  # the pose is next to an observed goal cell
    reason: str = ''  # why there is no pose (pose None): NO_FRONTIER or NOTHING_TO_REVEAL
    track_m: float = 0.0  # the robot's track while looking for the goals (track_length of the visited cells)
    guidance: float = 1.0  # the share of gain_m the likelihood had in the score (guidance_share)


def snap(cell, passable: np.ndarray, max_cells: float):
    """The passable cell nearest `cell` (row, col) within max_cells, or None."""
    H, W = passable.shape
    r, c = int(round(cell[0])), int(round(cell[1]))
    if not (0 <= r < H and 0 <= c < W):
        return None
    if passable[r, c]:
        return r, c
    k = int(math.ceil(max_cells))
    r0, c0 = max(0, r - k), max(0, c - k)
    window = passable[r0:r + k + 1, c0:c + k + 1]
    ys, xs = np.nonzero(window)
    if not len(ys):
        return None
    d = np.hypot(ys + r0 - r, xs + c0 - c)
    i = int(d.argmin())
    return (int(ys[i] + r0), int(xs[i] + c0)) if d[i] <= max_cells else None


def track_length(cells, resolution: float) -> float:
    """Metres along the robot's track through the cells (row, col) it stood on, in order: a move
    counts once it reaches TRACK_STEP_M from the last counted cell, so that a pose's jitter while the
    robot stands adds nothing (a slow walk still adds up)."""
    total, anchor = 0.0, None
    for cell in cells:
        if anchor is not None:
            d = math.hypot(cell[0] - anchor[0], cell[1] - anchor[1]) * resolution
            if d < TRACK_STEP_M:
                continue
            total += d
        anchor = cell
    return total


def guidance_share(track_m: float, guided_m: float) -> float:
    """The share of gain_m the likelihood keeps after track_m metres of looking: 1 at the start,
    falling linearly to 0 at guided_m (0: none from the start)."""
    return max(0.0, 1.0 - track_m / guided_m) if guided_m > 0 else 0.0


def likely_region(likelihood: np.ndarray, observed: np.ndarray):
    """The most likely goal region in unobserved space (bool (H, W)), or None when nothing is likely."""
    unseen = np.where(observed, 0.0, likelihood)
    peak = float(unseen.max()) if unseen.size else 0.0
    if peak <= 0:
        return None
    parts, _ = ndimage.label(unseen >= 0.5 * peak, structure=np.ones((3, 3)))
    return parts == parts.flat[int(unseen.argmax())]


def _heading(frm, to) -> float:
    return math.atan2(to[0] - frm[0], to[1] - frm[1])


def _nearest_in(mask: np.ndarray, cell, radius: int, weights=None):
    """The cell of mask nearest `cell` within a square of `radius` (or, with weights, the one of
    highest weight, nearest first among equals); None when there is none."""
    r, c = cell
    r0, c0 = max(0, r - radius), max(0, c - radius)
    ys, xs = np.nonzero(mask[r0:r + radius + 1, c0:c + radius + 1])
    if not len(ys):
        return None
    d = np.hypot(ys + r0 - r, xs + c0 - c)
    key = d if weights is None else -weights[ys + r0, xs + c0] + 1e-6 * d
    i = int(np.argmin(key))
    return int(ys[i] + r0), int(xs[i] + c0)


def _seen_goal_pose(goal_cells, observed, free, dist, resolution, weights):
    """The pose next to an observed goal cell, or None when no free cell is near one."""
    to_goal = geodesic(free | goal_cells, goal_cells) * resolution  # path length from the goal, not across walls
    # 1e-6: a resolution that travelled as float32 (0.05000000074505806) keeps the cells at approach_m
    near = free & (to_goal <= max(weights.approach_m, resolution * SQRT2) + 1e-6)
    near_seen = near & observed
    for cells in (near_seen, near):  # observed free cells first
        if not cells.any():
            continue
        reach = cells & np.isfinite(dist)
        if reach.any():  # nearest by path from the robot
            key = np.where(reach, dist, np.inf)
        else:  # no robot (or none reachable): nearest to the goal
            key = np.where(cells, to_goal, np.inf)
        r, c = np.unravel_index(int(np.argmin(key)), key.shape)
        goal = _nearest_in(goal_cells, (int(r), int(c)), int(math.ceil(2 * weights.approach_m / resolution)) + 2)
        yaw = _heading((r, c), goal) if goal is not None else 0.0
        d = float(dist[r, c]) * resolution
        return Candidate(int(r), int(c), yaw, -d, 1.0, d)
    return None


def near_cells(shape, cells, radius_m: float, resolution: float) -> np.ndarray:
    """bool (H, W): the grid cells within radius_m of any of cells, (row, col) (floats allowed)."""
    out = np.zeros(shape, bool)
    H, W = shape
    for r, c in cells or ():
        r, c = int(round(r)), int(round(c))
        if 0 <= r < H and 0 <= c < W:
            out[r, c] = True
    if not out.any():
        return out
    k = int(math.ceil(radius_m / resolution))
    # 1e-6: a resolution that travelled as float32 keeps the cells at radius_m
    disk = np.hypot(*np.mgrid[-k:k + 1, -k:k + 1]) * resolution <= radius_m + 1e-6
    return ndimage.binary_dilation(out, disk)


def refuted_goal_cells(goal_cells, refuted, resolution: float) -> np.ndarray:
    """bool (H, W): the goal cells 8-connected to one within REFUTED_RADIUS_M of a refuted pose."""
    near = near_cells(goal_cells.shape, refuted, REFUTED_RADIUS_M, resolution) & goal_cells
    if not near.any():
        return near
    parts, _ = ndimage.label(goal_cells, np.ones((3, 3), bool))
    return np.isin(parts, np.unique(parts[near])) & goal_cells


def plan_goal(observed, labels, likelihood, goals, resolution: float, robot=None,
              weights: ScoreWeights = ScoreWeights(), previous=None, visited=(), spent=(),
              refuted=()) -> GoalPlan:
    """The goal pose and ranked frontier candidates (see the module's docstring).

    observed bool (H, W); labels int (H, W) in the label convention (completed, or partial with -1);
    likelihood float (H, W) 0..1 (or 0..100 int8 percent, scaled); goals: goal layer indices (empty:
    no goal, an empty plan); resolution m per cell; robot: (row, col) cell (floats allowed) or None;
    previous: (row, col) of the frontier pose the robot was sent to last, or None; visited: (row,
    col) cells the robot has stood on while looking for these goals, in order, its own cell among
    them (the node and navbench pass it so; their track_length wears gain_m down);
    spent: (row, col) of the exploring poses it was sent to and reached; refuted: (row, col) of the
    seen-goal poses it reached without finding the goal."""
    goals = tuple(int(g) for g in goals)
    if not goals:
        return GoalPlan()
    observed = np.asarray(observed, bool)
    labels = np.asarray(labels)
    likelihood = np.asarray(likelihood)
    if likelihood.dtype == np.int8:
        likelihood = likelihood.astype(np.float32) / 100.0
    likelihood = np.clip(np.asarray(likelihood, np.float32), 0.0, 1.0)
    free = labels == FLOOR
    if robot is not None:
        robot = snap(robot, free, max(2.0, 0.5 / resolution))
    if robot is not None:
        source = np.zeros_like(free)
        source[robot] = True
        dist = geodesic(free, source)
    else:
        dist = np.full(free.shape, np.inf)
    track_m = track_length(visited, resolution)
    guidance = guidance_share(track_m, weights.guided_m) if weights.gain_m > 0 else 0.0
    goal_cells = observed & np.isin(labels, [1 + g for g in goals])
    if refuted:
        goal_cells &= ~refuted_goal_cells(goal_cells, refuted, resolution)
    if goal_cells.any():
        pose = _seen_goal_pose(goal_cells, observed, free, dist, resolution, weights)
        if pose is None:  # no free cell within approach_m of it by path: as near to it as the robot gets
            pose = _closer_look(goal_cells.astype(np.float32), free, dist, resolution, weights)
        if pose is not None:
            return GoalPlan(pose, [pose], goal_seen=True, track_m=track_m, guidance=guidance)
    if guidance < 1.0:  # the likelihood's weight worn down by the track: at 0 the nearest frontier, as FBE
        weights = replace(weights, gain_m=weights.gain_m * guidance, goal_dist=weights.goal_dist * guidance)
    # the caller's memory only (the node and navbench put the robot's cell in visited): without one,
    # as nearest-frontier exploration is, every frontier counts
    dropped = near_cells(free.shape, visited, VISITED_RADIUS_M, resolution) | \
        near_cells(free.shape, spent, SPENT_RADIUS_M, resolution)
    region = likely_region(likelihood, observed) if weights.goal_dist > 0 or robot is None else None
    onward = geodesic(free | region, region) if region is not None else np.zeros(free.shape)
    plan = _rank_frontiers(observed, free, likelihood, dist if robot is not None else None, onward,
                           resolution, weights, dropped)
    plan = _commit(plan, previous, resolution, weights.commit_m)
    if plan.pose is None and robot is not None:  # no frontier: look behind the furniture
        pose = _closer_look(_hidden_by_objects(observed, labels, likelihood), free & ~dropped, dist, resolution,
                            weights)
        if pose is not None:
            plan = GoalPlan(pose, [pose])
    if plan.pose is None:
        plan.reason = plan.reason or NO_FRONTIER
    plan.track_m, plan.guidance = track_m, guidance
    return plan


def _commit(plan: GoalPlan, previous, resolution: float, commit_m: float) -> GoalPlan:
    """The candidates re-ranked with commit_m added to those within COMMIT_RADIUS_M of previous."""
    if previous is None or commit_m <= 0 or not plan.candidates:
        return plan
    near = [math.hypot(c.row - previous[0], c.col - previous[1]) * resolution <= COMMIT_RADIUS_M
            for c in plan.candidates]
    if not any(near):
        return plan
    scored = [replace(c, score=c.score + commit_m) if n else c for c, n in zip(plan.candidates, near)]
    ranked = sorted(scored, key=lambda c: -c.score)  # stable: ties keep their rank
    return GoalPlan(ranked[0], ranked)


def _hidden_by_objects(observed, labels, likelihood) -> np.ndarray:
    """The unobserved cells next to (8-connected) an observed object cell, the space a robot's rays
    cannot reach past furniture, each weighted by its goal likelihood (a floor of 1e-3, so that
    an uninformative likelihood still leaves them to the path length); 0 elsewhere."""
    objects = observed & (labels > FLOOR)
    hidden = ~observed & ndimage.binary_dilation(objects, np.ones((3, 3), bool))
    return np.where(hidden, np.maximum(likelihood, 1e-3), 0.0).astype(np.float32)


def _closer_look(targets, free, dist, resolution, weights):
    """The reachable free cell nearest (straight line) to the target cell that scores best, facing
    it; a target (targets: float (H, W), > 0 on targets) counts when a reachable cell lies within
    2 approach_m of it, and scores gain_m * its value - the path length to that cell. None when no
    target is that near. The last resort of plan_goal: a seen goal no free cell is within
    approach_m of by path, or, with no frontier left, unseen space behind objects, where a goal may
    hide from every ray."""
    reach = free & np.isfinite(dist)
    if not targets.any() or not reach.any():
        return None
    far, (ny, nx) = ndimage.distance_transform_edt(~reach, return_indices=True)
    ty, tx = np.nonzero((targets > 0) & (far * resolution <= 2 * weights.approach_m + 1e-6))
    if not len(ty):
        return None
    ry, rx = ny[ty, tx], nx[ty, tx]
    path_m = dist[ry, rx] * resolution
    # the best target; among equals the nearest to its reachable cell
    score = weights.gain_m * targets[ty, tx] - path_m - 1e-6 * far[ty, tx]
    i = int(np.argmax(score))
    r, c = int(ry[i]), int(rx[i])
    return Candidate(r, c, _heading((r, c), (ty[i], tx[i])), float(score[i]), float(targets[ty[i], tx[i]]),
                     float(path_m[i]))


def _gain(unseen, unobserved, radius: int, stat: str) -> np.ndarray:
    """Each cell's gain: the highest ('max') or the mean ('mean') goal likelihood of the unobserved
    cells in the (2 radius + 1)-cell square around it; 0 where there are none."""
    size = 2 * radius + 1
    if stat == 'max':
        return ndimage.maximum_filter(unseen, size=size, mode='constant')
    if stat != 'mean':
        raise ValueError(f"gain_stat must be 'max' or 'mean', not {stat!r}")
    total = ndimage.uniform_filter(unseen, size=size, mode='constant')
    share = ndimage.uniform_filter(unobserved.astype(np.float32), size=size, mode='constant')
    return np.where(share > 1e-6, total / np.maximum(share, 1e-6), 0.0).astype(np.float32)


def _region_gain(unseen, observed, front, parts, count, radius: int, resolution: float) -> np.ndarray:
    """Each frontier cell's gain: the chance that the goal lies in the unobserved space behind its
    frontier, i.e. among the unobserved cells within `radius` cells whose nearest frontier cell
    belongs to it. The likelihood summed there (m^2 of expected goal surroundings) becomes a chance
    as 1 - exp(-mass / GOAL_AREA_M2): a faint likelihood gives ~0 everywhere and a flat high one ~1
    for every sizeable region, so both leave the choice to the path length (the nearest frontier)."""
    far, (iy, ix) = ndimage.distance_transform_edt(~front, return_indices=True)
    behind = ~observed & (far <= radius)
    owner = parts[iy[behind], ix[behind]]
    mass = np.bincount(owner, weights=unseen[behind], minlength=count + 1) * resolution ** 2
    chance = 1.0 - np.exp(-mass / GOAL_AREA_M2)
    chance[0] = 0.0
    return chance[parts].astype(np.float32)


def _rank_frontiers(observed, free, likelihood, dist, onward, resolution, weights, dropped=None) -> GoalPlan:
    """dist: path length (cells) from the robot (None: no robot); onward: from the most likely goal
    region (0: none); dropped: bool (H, W), cells no candidate may lie on (None: none)."""
    front = frontier_cells(observed, free)
    parts, count = ndimage.label(front, structure=np.ones((3, 3)))
    if not count:
        return GoalPlan()
    radius = max(1, int(round(weights.radius_m / resolution)))
    unseen = np.where(observed, 0.0, likelihood).astype(np.float32)
    if weights.gain_stat == 'region':
        gain = _region_gain(unseen, observed, front, parts, count, radius, resolution)
    else:
        gain = _gain(unseen, ~observed, radius, weights.gain_stat)
    dist_m = (dist if dist is not None else np.zeros(free.shape)) * resolution
    ys, xs = np.nonzero(front)
    onward_m = onward[ys, xs] * resolution
    finite = np.isfinite(onward_m)
    # a frontier with no known way on to the region counts as the farthest one
    onward_m = np.where(finite, onward_m, onward_m[finite].max() if finite.any() else 0.0)
    goal_dist = weights.goal_dist if dist is not None else max(weights.goal_dist, 1.0)
    s = weights.gain_m * gain[ys, xs] - dist_m[ys, xs] - goal_dist * onward_m
    ids = parts[ys, xs]
    sizes = np.bincount(ids, minlength=count + 1)
    s = np.where(np.isfinite(s), s, -np.inf)  # frontiers the robot cannot reach are out
    reachable = s > -np.inf
    if dropped is not None:
        fresh = ~dropped[ys, xs]
        if reachable.any() and not (reachable & fresh).any():
            return GoalPlan(reason=NOTHING_TO_REVEAL)
        reachable &= fresh
    keep = (sizes[ids] >= weights.min_frontier) & reachable
    if not keep.any():  # only small frontiers are left: those then
        keep = reachable
    if not keep.any():
        return GoalPlan()
    ys, xs, ids, s = ys[keep], xs[keep], ids[keep], s[keep]
    # each frontier's best cell: sort by score, the first of each id
    order = np.lexsort((-s, ids))
    first = order[np.r_[True, ids[order][1:] != ids[order][:-1]]]
    best = first[np.argsort(-s[first], kind='stable')][:weights.max_candidates]
    candidates = []
    for i in best:
        cell = (int(ys[i]), int(xs[i]))
        target = _nearest_in(unseen > 0, cell, radius, unseen) if gain[cell] > 0 else None
        if target is None:  # nothing likely: face the unobserved space next to the frontier
            target = _nearest_in(~observed, cell, 2)
        yaw = _heading(cell, target) if target is not None else 0.0
        candidates.append(Candidate(cell[0], cell[1], yaw, float(s[i]), float(gain[cell]), float(dist_m[cell])))
    return GoalPlan(candidates[0], candidates)


def pose_is_news(sent, goals, state: str, xy, robot_xy, min_change_m: float) -> bool:
    """Whether a goal pose goes out again (the node's hysteresis, so a navigator is not pre-empted at
    the map rate). sent: (goals, state, x, y) of the pose sent last, or None. Yes when nothing was
    sent, the goal or the state changed, the pose moved more than min_change_m, or the robot
    (robot_xy, None: unknown) stands within min_change_m of the pose sent last and the pose moved at
    all: the navigator has arrived there and would otherwise stay idle."""
    if sent is None or tuple(sent[0]) != tuple(goals) or sent[1] != state:
        return True
    moved = math.hypot(xy[0] - sent[2], xy[1] - sent[3])
    if moved > min_change_m:
        return True
    arrived = robot_xy is not None and math.hypot(robot_xy[0] - sent[2], robot_xy[1] - sent[3]) <= min_change_m
    return arrived and moved > 1e-3


def cell_to_world(info, row, col, yaw: float = 0.0) -> tuple:
    """A cell's centre and a grid heading -> (x, y, yaw) in the grid's frame (msg_adapters.GridInfo)."""
    a = info.yaw
    gx, gy = (col + 0.5) * info.resolution, (row + 0.5) * info.resolution
    x = info.origin[0] + math.cos(a) * gx - math.sin(a) * gy
    y = info.origin[1] + math.sin(a) * gx + math.cos(a) * gy
    return x, y, math.atan2(math.sin(a + yaw), math.cos(a + yaw))


def world_to_cell(info, x: float, y: float) -> tuple:
    """(x, y) in the grid's frame -> (row, col) as floats (cell centres at whole numbers)."""
    a = info.yaw
    dx, dy = x - info.origin[0], y - info.origin[1]
    gx = math.cos(a) * dx + math.sin(a) * dy
    gy = -math.sin(a) * dx + math.cos(a) * dy
    return gy / info.resolution - 0.5, gx / info.resolution - 0.5


def plan_for_result(result, robot_xy=None, weights: ScoreWeights = ScoreWeights(), previous_xy=None,
                    visited_xy=(), spent_xy=(), refuted_xy=()) -> GoalPlan:
    """plan_goal on a fastmap_ros.completion.completer.CompletionResult (its published grids);
    robot_xy: the robot's (x, y) in the map's frame, or None; previous_xy: the frontier pose sent
    last, (x, y) in that frame, or None; visited_xy: (x, y) where the robot has stood while looking
    for these goals; spent_xy: (x, y) of the exploring poses it reached; refuted_xy: (x, y) of the
    seen-goal poses it reached without finding the goal."""
    robot = world_to_cell(result.info, *robot_xy) if robot_xy is not None else None
    previous = world_to_cell(result.info, *previous_xy) if previous_xy is not None else None
    visited = [world_to_cell(result.info, x, y) for x, y in visited_xy]
    spent = [world_to_cell(result.info, x, y) for x, y in spent_xy]
    refuted = [world_to_cell(result.info, x, y) for x, y in refuted_xy]
    # the likelihood before rounding to percent: small probabilities still rank
    likelihood = result.goal_probability if result.goal_probability is not None else result.goal_percent
    return plan_goal(result.observed, result.labels, likelihood, result.goals,
                     result.info.resolution, robot, weights, previous, visited, spent, refuted)
