"""Training masks: the paper's two-phase ratio schedule and object-aware patch masking."""
import math

import numpy as np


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
