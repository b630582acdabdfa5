"""Map windows: random rotation + crop at 5 cm per cell, and the objmask50 evaluation cases."""
import math
from dataclasses import dataclass

import numpy as np

from msg_adapters import labels_to_layers, layers_to_labels

from fastmap_ros.model.layers import GRID, NUM_LAYERS, PATCH, WINDOW
from fastmap_ros.training.masking import make_mask, pick_goal
from fastmap_ros.worlds.perception_noise import PerceivedFloor


def load_floors(path: str, names=None, exclude=()) -> dict:
    """{name: bool (16, H, W)} from a maps .npz (format of the Gibson README)."""
    with np.load(path) as z:
        keys = [k for k in z.files if k != '__meta__']
        if names is not None:
            unknown = set(names) - set(keys)
            if unknown:
                raise KeyError(f'floors not in {path}: {sorted(unknown)}')
            keys = list(names)
        floors = {k: z[k].astype(bool) for k in keys if k not in exclude}
    for k, v in floors.items():
        if v.ndim != 3 or v.shape[0] != NUM_LAYERS:
            raise ValueError(f'{path}:{k} has shape {v.shape}, expected ({NUM_LAYERS}, H, W)')
    return floors


def rotated_window(floor: np.ndarray, angle_deg: float, rng: np.random.Generator, size: int = WINDOW):
    """Rotate `floor` about its centre (nearest neighbour) onto a canvas that holds all of it, pad the
    canvas to at least `size` a side, and return a uniformly placed size x size crop."""
    _, H, W = floor.shape
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    Hc = max(size, int(math.ceil(abs(H * c) + abs(W * s))))
    Wc = max(size, int(math.ceil(abs(W * c) + abs(H * s))))
    y0 = int(rng.integers(0, Hc - size + 1))
    x0 = int(rng.integers(0, Wc - size + 1))
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    yy += y0 + 0.5 - Hc / 2
    xx += x0 + 0.5 - Wc / 2
    # inverse rotation: canvas offset -> source offset
    sy = c * yy - s * xx + H / 2
    sx = s * yy + c * xx + W / 2
    iy = np.floor(sy).astype(np.int64)
    ix = np.floor(sx).astype(np.int64)
    inside = (iy >= 0) & (iy < H) & (ix >= 0) & (ix < W)
    out = floor[:, np.clip(iy, 0, H - 1), np.clip(ix, 0, W - 1)]
    out &= inside
    return out


def sample_window(floor: np.ndarray, rng: np.random.Generator, min_floor: float = 0.10,
                  tries: int = 100):
    """objmask50 steps 3-4: a random rotation, then up to `tries` crops until >= min_floor is floor.
    Returns the last crop tried (possibly below min_floor)."""
    angle = rng.uniform(0, 360)
    for _ in range(tries):
        win = rotated_window(floor, angle, rng)
        if win[0].mean() >= min_floor:
            break
    return win


def patch_presence(window: np.ndarray) -> np.ndarray:
    """(C, 224, 224) -> (196, C) bool: which layers each patch holds (row-major patch order)."""
    C = window.shape[0]
    p = window.reshape(C, GRID, PATCH, GRID, PATCH).any(axis=(2, 4))
    return p.reshape(C, GRID * GRID).T


def patch_mask_to_cells(mask: np.ndarray) -> np.ndarray:
    """(196,) bool patch mask -> (224, 224) bool cell mask."""
    return np.kron(mask.reshape(GRID, GRID), np.ones((PATCH, PATCH), dtype=bool)).astype(bool)


@dataclass
class Case:
    truth: np.ndarray     # bool (16, 224, 224)
    observed: np.ndarray  # bool (224, 224)
    goal: int             # layer index 1..15

    @property
    def layers(self) -> np.ndarray:
        return (self.truth & self.observed).astype(np.uint8)


def objmask50_case(floors: list, rng: np.random.Generator, ratio: float = 0.5) -> Case:
    """One case of EVAL_PROTOCOL.md: random floor, rotation, crop, goal with >= 4 cells, patch mask."""
    while True:
        floor = floors[int(rng.integers(len(floors)))]
        win = sample_window(floor, rng)
        counts = win.reshape(NUM_LAYERS, -1).sum(1)
        goal = pick_goal(counts, rng)
        if goal < 0:
            continue
        mask = make_mask(patch_presence(win), ratio, goal, rng)
        return Case(win, ~patch_mask_to_cells(mask), goal)


def objmask50_cases(floors: dict, count: int, seed: int = 0) -> list:
    rng = np.random.default_rng(seed)
    floor_list = [floors[k] for k in sorted(floors)]
    return [objmask50_case(floor_list, rng) for _ in range(count)]


@dataclass
class NoisyCase(Case):
    """A case whose input is what a noisy robot perceives of its observed cells; truth, observed
    (the cells scored as seen) and goal as the clean case's."""
    input_layers: np.ndarray = None  # uint8 (16, 224, 224)
    input_observed: np.ndarray = None  # bool (224, 224): observed less the walls that returned nothing


def noisy_cases(cases: list, noise: str, seed: int = 0) -> list:
    """The cases as a robot with perception noise (worlds/perception_noise.py, one view: no drift)
    sees their observed cells; case k with noise seed (seed, k). 'clean' gives the cases as they are."""
    if noise == 'clean':
        return list(cases)
    out = []
    for k, c in enumerate(cases):
        perceived = PerceivedFloor(layers_to_labels(c.truth.astype(np.uint8)), noise, (seed, k)).perceived
        seen = c.observed & (perceived >= 0)
        layers, _ = labels_to_layers(np.where(seen, perceived, -1).astype(np.int8), NUM_LAYERS)
        out.append(NoisyCase(c.truth, c.observed, c.goal, layers & seen, seen))
    return out


def cases_to_arrays(cases: list) -> dict:
    """The predictor input of EVAL_PROTOCOL.md (without names and resolution)."""
    return {
        'layers': np.stack([c.layers for c in cases]),
        'observed': np.stack([c.observed for c in cases]),
        'goal': np.array([c.goal for c in cases], dtype=np.int16),
    }


def floor_weights(floors: list) -> np.ndarray:
    """Sample floors in proportion to their floor area, so large floors give more windows."""
    area = np.array([f[0].sum() for f in floors], dtype=np.float64)
    return area / area.sum()


def training_windows(floors: list, rng: np.random.Generator, count: int):
    """Yield `count` random windows (rotation + crop with >= 10% floor) from area-weighted floors."""
    w = floor_weights(floors)
    for _ in range(count):
        yield sample_window(floors[int(rng.choice(len(floors), p=w))], rng)
