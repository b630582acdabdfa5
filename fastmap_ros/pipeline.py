"""Map completion from grids to grids (ROS-free): the one place where the completer node and the
offline bag tool turn an input map into outputs, so both give identical results for the same input.

Input: a label grid (int8: -1 unknown, 0 observed with no layer, 1 + i layer i) or 16 layer
probabilities with an observed mask. Output (CompletionResult): the completed label grid (observed
cells keep their input label exactly), the goal likelihood in percent 0..100, optionally the
completed layers in percent, all in the input's geometry.
"""
import re
import time
from dataclasses import dataclass, field

import numpy as np

from msg_adapters import (DataLengthError, EMPTY, fill_grid, GeometryError, grid_info, grid_values,
                          labels_to_layers, LayerMismatchError, layers_to_labels, probs_to_percent,
                          stack_layer_grids, UNKNOWN)

from .goals import GoalError
from .inference import FastMap
from .layers import RESOLUTION_M
from .tiling import complete_map, model_grid_shape

# about 1 kB of working memory per cell was measured on 896 x 896 maps: 2 M cells stay near 2 GB
DEFAULT_MAX_CELLS = 2_000_000
MAX_OVERLAP = 0.75
MAX_SMOOTHING = 20.0
COMPLETED_MAP = 'completed_map'
GOAL_LIKELIHOOD = 'goal_likelihood'


def layer_topic_name(name: str) -> str:
    """A layer name as one topic name token: 'potted plant' -> 'potted_plant',
    'dining-table' -> 'dining_table' (ROS names allow only letters, digits and underscores)."""
    return re.sub(r'[^0-9A-Za-z_]', '_', name.strip())


def layer_topics(base: str, layer_names) -> list:
    """'<base>/<layer>' for every layer, in layer order."""
    return [f'{base.rstrip("/")}/{layer_topic_name(name)}' for name in layer_names]


def layers_description(layer_names) -> dict:
    """The label convention as published on /fastmap/layers (JSON)."""
    return {'layers': list(layer_names),
            'labels': {name: i + 1 for i, name in enumerate(layer_names)},
            'unknown': UNKNOWN, 'empty': EMPTY}


def gaussian_kernel(sigma: float) -> np.ndarray:
    radius = max(1, int(np.ceil(3.0 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return (k / k.sum()).astype(np.float32)


def smooth(values: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur (sigma in cells, edges extended) of a 2-D float array; 0 = copy."""
    values = np.asarray(values, np.float32)
    if sigma <= 0:
        return values.copy()
    k = gaussian_kernel(sigma)
    r = len(k) // 2
    out = values
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (r, r)
        padded = np.pad(out, pad, mode='edge')
        n = out.shape[axis]
        acc = np.zeros_like(out)
        for i, w in enumerate(k):
            acc += w * (padded[i:i + n] if axis == 0 else padded[:, i:i + n])
        out = acc
    return out


class LayerSets:
    """Layer grids gathered into complete sets by header stamp (the node and the bag tool): a set
    is complete once every layer arrived; older unfinished sets are then given up, and so is the
    oldest while more than max_partial sets wait. Not thread-safe (the node holds its lock)."""

    def __init__(self, num_layers: int, max_partial: int):
        self.num_layers, self.max_partial = num_layers, max_partial
        self.partial = {}  # stamp -> {layer index: msg}
        self.incomplete = 0  # sets given up so far
        self.dropped = []  # (stamp, layers it had) of the sets given up by the last add()

    def add(self, index: int, msg):
        """-> the set's messages in layer order once complete, else None."""
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        parts = self.partial.setdefault(stamp, {})
        parts[index] = msg
        complete = len(parts) == self.num_layers
        if complete:
            del self.partial[stamp]
            stale = [s for s in self.partial if s < stamp]  # older sets will never be used
        else:
            stale = sorted(self.partial)[:max(0, len(self.partial) - self.max_partial)]
        self.dropped = [(s, len(self.partial.pop(s))) for s in stale]
        self.incomplete += len(self.dropped)
        return [parts[i] for i in range(self.num_layers)] if complete else None

    def finish(self):
        """The input ended: every waiting set is given up."""
        self.incomplete += len(self.partial)
        self.partial.clear()


@dataclass
class CompletionResult:
    labels: np.ndarray  # int8 (H, W): -1 never appears, observed cells are the input's labels
    goal_percent: np.ndarray  # int8 (H, W) 0..100 (all 0 without a goal)
    layer_percent: object  # int8 (16, H, W) 0..100, or None unless publish_layers
    info: object  # msg_adapters.GridInfo of the input (geometry, frame, stamp)
    goals: tuple = ()
    timings: dict = field(default_factory=dict)  # adapters_ms (all but the model), model_ms, post_ms, total_ms

    def grids(self, layer_names) -> dict:
        """Output grids keyed by topic name relative to the output prefix."""
        out = {COMPLETED_MAP: self.labels, GOAL_LIKELIHOOD: self.goal_percent}
        if self.layer_percent is not None:
            for name, values in zip(layer_names, self.layer_percent):
                out[f'{COMPLETED_MAP}/{layer_topic_name(name)}'] = values
        return out

    def messages(self, make_msg, layer_names) -> dict:
        """The output grids as OccupancyGrid messages made by make_msg() (rclpy or rosbags class),
        carrying the input's header and geometry."""
        return {topic: fill_grid(make_msg(), self.info, values)
                for topic, values in self.grids(layer_names).items()}


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


class _Setting:
    """A numeric setting checked on every assignment (kind, lowest, highest or None)."""

    def __init__(self, kind, lo, hi, what):
        self.kind, self.lo, self.hi, self.what = kind, lo, hi, what

    def __set_name__(self, owner, name):
        self.attr = '_' + name

    def __get__(self, obj, objtype=None):
        return self if obj is None else getattr(obj, self.attr)

    def __set__(self, obj, value):
        value = self.kind(value)
        if not (self.lo <= value and (self.hi is None or value <= self.hi)):
            bound = f'in {self.lo}..{self.hi}' if self.hi is not None else f'>= {self.lo}'
            raise ValueError(f'{self.what} must be {bound}, got {value}')
        setattr(obj, self.attr, value)


class MapCompleter:
    """A FastMap model plus the completion settings; every numeric decision lives here."""

    overlap = _Setting(float, 0.0, MAX_OVERLAP, 'window overlap')
    smoothing = _Setting(float, 0.0, MAX_SMOOTHING, 'likelihood smoothing (cells)')
    max_cells = _Setting(int, 1, None, 'max_cells')
    threshold = _Setting(float, 0.0, 1.0, 'label threshold')

    def __init__(self, model: FastMap = None, *, model_path: str = None, threads: int = None,
                 backend: str = None, overlap: float = 0.25, smoothing: float = 0.0,
                 publish_layers: bool = False, max_cells: int = DEFAULT_MAX_CELLS,
                 threshold: float = 0.5, background: bool = False, on_backend=None):
        """background, on_backend: as FastMap's (prepare an ORT backend without waiting for it)."""
        self.model = model if model is not None else FastMap(
            model_path or None, threads=threads, backend=backend, background=background,
            on_backend=on_backend)
        self.overlap = overlap
        self.smoothing = smoothing
        self.publish_layers = bool(publish_layers)
        self.max_cells = max_cells
        self.threshold = threshold

    @property
    def layer_names(self) -> tuple:
        return self.model.layer_names

    @property
    def num_layers(self) -> int:
        return len(self.model.layer_names)

    def check_goals(self, goals) -> tuple:
        goals = tuple(int(g) for g in goals)
        bad = [g for g in goals if not 1 <= g < self.num_layers]
        if bad:
            raise GoalError(f'goal layer indices must be in 1..{self.num_layers - 1}, got {bad}')
        return goals

    def _check_geometry(self, info, shape):
        if info.num_cells > self.max_cells:
            raise GeometryError(f'invalid map geometry: {info.width} x {info.height} = '
                                f'{info.num_cells} cells exceeds max_cells={self.max_cells}')
        # the model works on 5 cm cells: a coarse map grows when resampled, and that grid is what
        # takes the memory
        h5, w5 = model_grid_shape(info.shape, info.resolution)
        if h5 * w5 > self.max_cells:
            raise GeometryError(
                f'invalid map geometry: {info.width} x {info.height} cells at {info.resolution:g} m '
                f'are {w5} x {h5} = {h5 * w5} cells at the model\'s {RESOLUTION_M:g} m, '
                f'exceeds max_cells={self.max_cells}')
        if tuple(shape) != info.shape:
            raise DataLengthError(f'grid has shape {tuple(shape)}, info says {info.shape}')

    # --- arrays in ---------------------------------------------------------------------------
    def complete_labels(self, labels, info, goals=()) -> CompletionResult:
        """labels int8 (H, W) in the label convention, info the grid's GridInfo, goals layer indices."""
        t0 = time.perf_counter()
        labels = np.asarray(labels)
        self._check_geometry(info, labels.shape)
        goals = self.check_goals(goals)
        layers, observed = labels_to_layers(labels, self.num_layers)
        labels = np.asarray(labels, np.int8)
        return self._complete(layers.astype(np.float32), observed, info, goals, labels, t0)

    def complete_layer_probs(self, probs, observed, info, goals=()) -> CompletionResult:
        """probs (16, H, W) in [0, 1], observed bool (H, W), info GridInfo, goals layer indices."""
        t0 = time.perf_counter()
        probs = np.asarray(probs, np.float32)
        observed = np.asarray(observed, bool)
        if probs.ndim != 3 or probs.shape[0] != self.num_layers:
            raise LayerMismatchError(f'expected {self.num_layers} layers, got shape {probs.shape}')
        self._check_geometry(info, probs.shape[1:])
        if observed.shape != probs.shape[1:]:
            raise DataLengthError(f'observed has shape {observed.shape}, layers {probs.shape[1:]}')
        if not np.isfinite(probs).all():
            raise LayerMismatchError('layer probabilities must be finite')
        goals = self.check_goals(goals)
        probs = np.clip(probs, 0.0, 1.0)
        # observed cells are labelled from what was seen alone, not from the completed map
        seen_labels = layers_to_labels(probs, threshold=self.threshold)
        return self._complete(probs, observed, info, goals, seen_labels, t0)

    # --- messages in (rclpy or rosbags OccupancyGrid) -----------------------------------------
    def complete_label_msg(self, msg, goals=()) -> CompletionResult:
        t0 = time.perf_counter()
        info = grid_info(msg, max_cells=self.max_cells)
        labels = grid_values(msg, info)
        result = self.complete_labels(labels, info, goals)
        result.timings['adapters_ms'] += _ms(t0) - result.timings['total_ms']
        result.timings['total_ms'] = _ms(t0)
        return result

    def complete_layer_msgs(self, msgs, goals=()) -> CompletionResult:
        """msgs: one layer grid per layer, in layer order, sharing geometry and stamp."""
        t0 = time.perf_counter()
        probs, observed, info = stack_layer_grids(list(msgs), self.num_layers, self.max_cells)
        result = self.complete_layer_probs(probs, observed, info, goals)
        result.timings['adapters_ms'] += _ms(t0) - result.timings['total_ms']
        result.timings['total_ms'] = _ms(t0)
        return result

    # --- the completion ------------------------------------------------------------------------
    def _complete(self, layers, observed, info, goals, input_labels, t0) -> CompletionResult:
        t_model = time.perf_counter()
        probs, likelihood = complete_map(self.model, layers, observed, info.resolution,
                                         goals=goals, overlap=self.overlap)
        model_ms = _ms(t_model)
        t_post = time.perf_counter()
        if goals and self.smoothing > 0:
            # spread the likelihood into unobserved space; observed cells keep their known value
            likelihood = np.where(observed, likelihood, smooth(likelihood, self.smoothing))
        labels = layers_to_labels(probs, threshold=self.threshold)
        labels = np.where(observed, input_labels, labels).astype(np.int8)
        goal_percent = probs_to_percent(likelihood)
        layer_percent = probs_to_percent(probs) if self.publish_layers else None
        post_ms = _ms(t_post)
        total = _ms(t0)
        timings = {'adapters_ms': total - model_ms, 'model_ms': model_ms,
                   'post_ms': post_ms, 'total_ms': total}
        return CompletionResult(labels, goal_percent, layer_percent, info, goals, timings)
