"""Perception noise: the partial label grid a robot's segmenter, depth projection and SLAM would make
of a true floor, in place of the perfect one (numpy, scipy).

A semantic map is a segmenter's masks projected through depth with a SLAM pose; each part errs:
- misses: an object instance is not segmented (more often the smaller it is); its cells stay an
  obstacle with no layer (label 0), as the depth camera still sees something there;
- confusions: an instance is segmented as another, usually similar, category;
- smears: an instance's mask bleeds over the depth edge onto the floor around it;
- false positives: object-sized blobs of some category on seen floor;
- wall holes: glass and thin walls return no range, so stretches of wall stay unknown;
- drift: the pose error grows along the trajectory, so the part of the map seen later is shifted
  and turned against what was seen before (walls and objects double).

Every decision is made per object instance (or per place) from the noise seed, never per state, so
it holds over an episode: a missed chair stays missed, a false positive stays where it was. Drift
needs the order in which the cells were seen: `noisy_labels` takes the observed masks of the
trajectory so far (each containing the one before), and shifts the cells first seen in each by that
state's pose error.

The levels are LEVELS below (clean, low, medium, high); the figures each parameter rests on:
- misses by footprint (below 0.1 m^2, 0.1-1 m^2, above): Mask R-CNN on COCO has AP about 0.2 on
  small, 0.4 on medium and 0.5 on large objects (He et al. 2017); SemExp and PEANUT map with it.
  medium: 0.5 / 0.25 / 0.1.
- confusions: TIDE (Bolya et al. 2020) finds classification errors the largest error type of COCO
  detectors, a few AP points; medium 8% of instances, to a similar category (SIMILAR).
- smears: flying pixels at depth edges span 1-3 px of a 640 px depth image, 2-10 cm at 1-3 m;
  medium: half the instances bleed 1-2 cells (5-10 cm).
- false positives: about one false detection per indoor image at score 0.5, most rejected by
  multi-frame fusion; medium 0.15 object-sized blobs per 10 m^2 of floor.
- wall holes: a LiDAR or depth camera gets no return from glass beyond grazing angles; glass and
  thin walls make up a few % of indoor walls; medium 5% of 1 m wall tiles.
- drift: visual odometry and ORB-SLAM2 without loop closure drift 1-2% of the distance (KITTI, TUM
  RGB-D), wheel odometry more; with loop closure the absolute trajectory error stays within a few
  cm to 0.3 m indoors. medium: 1% and 0.1 degrees per metre, bounded at 0.25 m; high: 2% and
  0.3 degrees per metre, unbounded (no loop closure).
"""
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

RES = 0.05
STEP_M = 3.0  # path between two exploration states (120 m over at most 40 states)
LAYERS = 16
# categories a segmenter confuses (layer indices): chair-couch, couch-bed, plant-vase, toilet-sink,
# tv-refrigerator (dark rectangles), table-bed, oven-refrigerator-sink (kitchen), book-clock,
# vase-bottle-cup
SIMILAR = {1: (2, 7), 2: (1, 4), 3: (13,), 4: (2, 7), 5: (9,), 6: (10, 8), 7: (1, 4), 8: (10, 9),
           9: (5, 8), 10: (8, 6), 11: (12,), 12: (11,), 13: (3, 15), 14: (15, 13), 15: (14, 13)}


@dataclass(frozen=True)
class NoiseLevel:
    miss: tuple = (0.0, 0.0, 0.0)  # miss rate of instances below 0.1 m^2, 0.1-1 m^2, above 1 m^2
    confusion: float = 0.0  # rate of instances seen as another category
    smear: float = 0.0  # rate of instances whose mask bleeds onto the floor around them
    smear_cells: int = 0  # how far it bleeds at most (5 cm cells)
    false_per_10m2: float = 0.0  # false positive blobs per 10 m^2 of floor
    wall_holes: float = 0.0  # share of wall stretches that return nothing
    drift: float = 0.0  # translation drift, metres per metre travelled
    drift_deg: float = 0.0  # rotation drift, degrees per metre travelled
    drift_bound_m: float = 0.0  # loop closure keeps the translation error within this (0: no bound)


LEVELS = {
    'clean': NoiseLevel(),
    'low': NoiseLevel((0.3, 0.1, 0.03), 0.03, 0.3, 1, 0.05, 0.02, 0.005, 0.05, 0.10),
    'medium': NoiseLevel((0.5, 0.25, 0.1), 0.08, 0.5, 2, 0.15, 0.05, 0.01, 0.1, 0.25),
    'high': NoiseLevel((0.7, 0.4, 0.2), 0.15, 0.7, 3, 0.4, 0.1, 0.02, 0.3, 0.0),
}
NOISE_LEVELS = tuple(LEVELS)


def level(name) -> NoiseLevel:
    if isinstance(name, NoiseLevel):
        return name
    if name not in LEVELS:
        raise ValueError(f'noise level must be one of {NOISE_LEVELS}, not {name!r}')
    return LEVELS[name]


class PerceivedFloor:
    """One floor as a noisy robot perceives it, for one noise seed: `perceived` (H, W) int8 is the
    true label grid after misses, confusions, smears, false positives and wall holes (-1 where a wall
    returns nothing); drift is applied per state by noisy_labels."""

    def __init__(self, labels: np.ndarray, noise='medium', seed=0):
        self.level = lv = level(noise)
        self.truth = np.asarray(labels, np.int8)
        self.seed = seed
        rng = np.random.default_rng([int(s) for s in np.atleast_1d(seed)] + [7])
        out = self.truth.copy()
        if lv != LEVELS['clean']:
            floor = self.truth == 1
            for layer in range(2, LAYERS + 1):
                parts, n = ndimage.label(self.truth == layer, np.ones((3, 3), bool))
                if not n:
                    continue
                sizes = np.bincount(parts.ravel(), minlength=n + 1)[1:] * RES * RES
                for k in range(n):
                    cells = parts == k + 1
                    u = rng.random(4)
                    miss = lv.miss[0] if sizes[k] < 0.1 else lv.miss[1] if sizes[k] < 1.0 else lv.miss[2]
                    if u[0] < miss:
                        out[cells] = 0
                        continue
                    label = layer
                    if u[1] < lv.confusion:
                        label = 1 + int(rng.choice(SIMILAR[layer - 1]))
                        out[cells] = label
                    if u[2] < lv.smear and lv.smear_cells:
                        grow = int(rng.integers(1, lv.smear_cells + 1))
                        bleed = ndimage.binary_dilation(cells, np.ones((3, 3), bool), grow) & floor & (out == 1)
                        out[bleed] = label
            area = float(floor.sum()) * RES * RES
            ys, xs = np.nonzero(floor)
            for _ in range(int(rng.poisson(lv.false_per_10m2 * area / 10.0)) if len(ys) else 0):
                i = int(rng.integers(len(ys)))
                r = int(rng.integers(3, 9))  # 0.15-0.45 m a side
                box = np.s_[ys[i]:ys[i] + r, xs[i]:xs[i] + r]
                patch = out[box]
                patch[patch == 1] = int(rng.integers(2, LAYERS + 1))
            if lv.wall_holes > 0:
                out[self._holes(floor, rng)] = -1
        self.perceived = out

    def _holes(self, floor, rng) -> np.ndarray:
        """Wall cells (no layer, next to floor) of the stretches that return nothing: the wall is cut
        into 1 m tiles, each missing with the level's rate."""
        wall = (self.truth == 0) & ndimage.binary_dilation(floor, np.ones((3, 3), bool), 2)
        H, W = wall.shape
        tile = int(round(1.0 / RES))
        gone = rng.random((-(-H // tile), -(-W // tile))) < self.level.wall_holes
        return wall & np.kron(gone, np.ones((tile, tile), bool))[:H, :W]

    def pose_errors(self, states: int) -> np.ndarray:
        """(states, 3) pose error (dy, dx in cells, angle in radians) at each state of a trajectory:
        a random walk with the level's drift per STEP_M travelled, from the seed (the same seed, the
        same walk), bounded by loop closure where the level has a bound."""
        lv = self.level
        rng = np.random.default_rng([int(s) for s in np.atleast_1d(self.seed)] + [11])
        steps = rng.normal(size=(max(states, 1), 3)) * np.array(
            [lv.drift * STEP_M / RES] * 2 + [np.radians(lv.drift_deg) * STEP_M])
        steps[0] = 0.0  # the map starts where the robot starts
        walk = np.cumsum(steps, 0)
        if lv.drift_bound_m > 0:
            r = np.hypot(walk[:, 0], walk[:, 1])
            cap = lv.drift_bound_m / RES
            walk[:, :2] *= np.minimum(1.0, cap / np.maximum(r, 1e-9))[:, None]
        return walk[:states]

    def noisy_labels(self, history) -> np.ndarray:
        """int8 (H, W) label grid (-1 unknown) of the last of `history`, a trajectory's observed masks
        in order (each containing the one before; one mask alone: no drift): the perceived floor on
        the cells seen, each part of them taken through the pose error of the state it was first
        seen in."""
        history = [np.asarray(h, bool) for h in history]
        first_seen = np.full(history[-1].shape, -1, np.int32)
        for k in range(len(history) - 1, -1, -1):
            first_seen[history[k]] = k
        return self.noisy_labels_first_seen(first_seen)

    def noisy_labels_first_seen(self, first_seen) -> np.ndarray:
        """noisy_labels of a trajectory given as int (H, W): the index of the state each cell was
        first seen in (-1: not seen yet); what a robot that keeps one such map needs (navbench)."""
        first_seen = np.asarray(first_seen)
        last = first_seen >= 0
        states = int(first_seen.max()) + 1 if last.any() else 1
        if self.level.drift == 0 and self.level.drift_deg == 0 or states == 1:
            return np.where(last, self.perceived, -1).astype(np.int8)
        H, W = last.shape
        out = np.full((H, W), -1, np.int8)
        errors = self.pose_errors(states)
        cells = np.flatnonzero(last)
        cells = cells[np.argsort(first_seen.ravel()[cells], kind='stable')]
        bounds = np.searchsorted(first_seen.ravel()[cells], np.arange(states + 1))
        for k, (dy, dx, a) in enumerate(errors):
            ys, xs = np.divmod(cells[bounds[k]:bounds[k + 1]], W)
            if not len(ys):
                continue
            cy, cx = ys.mean(), xs.mean()  # the pose error turns the scan about where it was taken
            c, s = np.cos(a), np.sin(a)
            sy = np.rint(cy + c * (ys - cy) - s * (xs - cx) - dy).astype(np.int64)
            sx = np.rint(cx + s * (ys - cy) + c * (xs - cx) - dx).astype(np.int64)
            ok = (sy >= 0) & (sy < H) & (sx >= 0) & (sx < W)
            vals = np.zeros(len(ys), np.int8)  # seen past the floor's edge: no layer
            vals[ok] = self.perceived[sy[ok], sx[ok]]
            out[ys, xs] = vals
        return out


def trajectory_starts(observed: np.ndarray) -> np.ndarray:
    """int (states,): for each state of a floor's states file (trajectories one after another), the
    index of its trajectory's first state: a state starts a trajectory where it does not contain the
    state before it."""
    starts = np.zeros(len(observed), np.int64)
    for i in range(1, len(observed)):
        grows = not (observed[i - 1] & ~observed[i]).any()
        starts[i] = starts[i - 1] if grows else i
    return starts
