"""Training masks: the paper's two-phase ratio schedule, object-aware patch masking, and exploration masks."""
import math

import numpy as np
from scipy import ndimage


def mask_ratio(step: int, total_steps: int, rng: np.random.Generator,
               warm_low: float = 0.15, warm_high: float = 0.20, start: float = 0.15,
               end: float = 0.75) -> float:
    """First quarter: uniform in [15%, 20%]. Then cosine from 15% to 75% over the remaining steps."""
    warm = total_steps // 4
    if step < warm:
        return float(rng.uniform(warm_low, warm_high))
    t = (step - warm) / max(1, total_steps - warm - 1)
    t = min(1.0, max(0.0, t))
    return start + (end - start) * (1 - math.cos(math.pi * t)) / 2


def make_mask(presence: np.ndarray, ratio: float, goal: int, rng: np.random.Generator) -> np.ndarray:
    """Patch mask (P,) bool: every patch holding `goal` (if goal >= 1), then random patches until
    round(ratio * P) are masked. presence: (P, C) bool, which layers each patch holds."""
    num = presence.shape[0]
    target = int(round(ratio * num))
    mask = np.zeros(num, dtype=bool)
    if goal >= 1:
        mask |= presence[:, goal]
    missing = target - int(mask.sum())
    if missing > 0:
        free = np.flatnonzero(~mask)
        mask[rng.choice(free, size=missing, replace=False)] = True
    return mask


def make_explore_mask(presence: np.ndarray, goal: int, rng: np.random.Generator,
                      max_share: float = 0.8, clear: int = 2) -> np.ndarray:
    """Patch mask (P,) bool of a robot that has explored part of the window and not yet seen the goal:
    a 4-connected region of floor patches grown in random order from a random floor patch (its size
    drawn towards small ones, up to max_share of them) and the patches bordering it (the walls and
    objects it saw) are observed, the rest is masked; patches holding `goal` (if goal >= 1), and those
    within `clear` patches of them, are never observed (a robot that close would have seen the goal).
    This is what the model meets on a robot (one seen blob, everything beyond it unknown), which
    random patches are not."""
    num = presence.shape[0]
    side = int(round(num ** 0.5))
    mask = np.ones(num, dtype=bool)
    hidden = presence[:, goal] if goal >= 1 else np.zeros(num, dtype=bool)
    if clear > 0 and hidden.any():
        hidden = ndimage.binary_dilation(hidden.reshape(side, side), np.ones((3, 3), bool), clear).reshape(-1)
    floor = np.flatnonzero(presence[:, 0] & ~hidden)
    if not len(floor):
        return mask
    size = 1 + int(rng.random() ** 2 * max_share * len(floor))  # a robot has mostly seen little of a window
    seen, grow = set(), [int(rng.choice(floor))]
    while grow and len(seen) < size:
        i = grow.pop(int(rng.integers(len(grow))))
        if i in seen:
            continue
        seen.add(i)
        r, c = divmod(i, side)
        grow += [n for n in (i - side if r else -1, i + side if r < side - 1 else -1,
                             i - 1 if c else -1, i + 1 if c < side - 1 else -1)
                 if n >= 0 and n not in seen and presence[n, 0] and not hidden[n]]
    region = np.zeros(num, dtype=bool)
    region[list(seen)] = True
    in_view = ndimage.binary_dilation(region.reshape(side, side)).reshape(-1)  # the region and its 4-neighbours
    mask[in_view & ~hidden] = False
    return mask


def draw_goal(cell_counts: np.ndarray, rng: np.random.Generator, p_object: float, p_uncond: float):
    """A training case's goal and the goal its mask holds: with probability p_uncond no goal (-1);
    otherwise pick_goal's, masked object-aware (all its patches) with probability p_object, else
    randomly. -> (goal, goal for make_mask: the goal or -1)."""
    u = rng.random()
    goal = pick_goal(cell_counts, rng) if u >= p_uncond else -1
    return goal, (goal if goal >= 1 and u >= 1 - p_object else -1)


def pick_goal(cell_counts: np.ndarray, rng: np.random.Generator, min_cells: int = 4) -> int:
    """A goal layer (1..C-1) with at least min_cells cells, uniformly; -1 if there is none."""
    candidates = np.flatnonzero(cell_counts[1:] >= min_cells) + 1
    return int(rng.choice(candidates)) if len(candidates) else -1
