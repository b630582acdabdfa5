"""Map completion from grids to grids (ROS-free): the one place where the completer node and the
offline bag tool turn an input map into outputs, so both give identical results for the same input.

Input: a label grid (int8: -1 unknown, 0 observed with no layer, 1 + i layer i) or 16 layer
probabilities with an observed mask. Output (CompletionResult): the completed label grid (observed
cells keep their input label exactly), the goal likelihood in percent 0..100, optionally the
completed layers in percent, all in the input's geometry.
"""
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from msg_adapters import (DataLengthError, fill_grid, GeometryError, grid_info, grid_values,
                          labels_to_layers, LayerMismatchError, layers_to_labels, occupancy_to_labels,
                          probs_to_percent, stack_layer_grids)
from msg_adapters.labels import FLOOR_LAYER

from fastmap_ros import settings
from fastmap_ros.completion.goals import GoalError
from fastmap_ros.completion.topics import COMPLETED_MAP, GOAL_LIKELIHOOD, layer_topic_name
from fastmap_ros.model.layers import RESOLUTION_M
from fastmap_ros.runtime.house_map import house_map_of
from fastmap_ros.runtime.house_prior import house_prior_of
from fastmap_ros.runtime.inference import FastMap
from fastmap_ros.runtime.tiling import complete_map, complete_maps, model_grid_shape, WindowCache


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


@dataclass
class CompletionResult:
    labels: np.ndarray  # int8 (H, W): -1 never appears, observed cells are the input's labels
    goal_percent: np.ndarray  # int8 (H, W) 0..100 (all 0 without a goal)
    layer_percent: object  # int8 (16, H, W) 0..100, or None unless publish_layers
    info: object  # msg_adapters.GridInfo of the input (geometry, frame, stamp)
    goals: tuple = ()
    observed: object = None  # bool (H, W): the input's observed cells
    timings: dict = field(default_factory=dict)  # adapters_ms (all but the model), model_ms, post_ms, total_ms
    goal_probability: object = None  # float32 (H, W) 0..1: goal_percent before rounding (None without a goal)
    floor_percent: object = None  # int8 (H, W) 0..100: the completion's floor probability (completed_occupancy)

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


def with_prior(source: str, prior, marginal, observed) -> np.ndarray:
    """The goal likelihood with the goal prior in unobserved cells: the prior itself ('prior') or
    its geometric mean with the per-window marginal ('fused'); observed cells keep the marginal's
    value (what was seen)."""
    unseen = prior if source == 'prior' else np.sqrt(prior * np.clip(marginal, 0.0, 1.0))
    return np.where(observed, marginal, unseen).astype(np.float32)


# the goal category drawn into unseen space (goal_where_likely), chosen on the val splits
# (docs/EVALUATION.md, "Where the goal is drawn"): only where the likelihood is at least this (the
# prior's "no") ...
GOAL_DRAW_MIN_LIKELIHOOD = 0.02
# ... and only as blobs of at most this area (m^2, about a large bed's): the larger ones are the
# goal conditioning's smears along the edge of what was seen, not an object
GOAL_DRAW_MAX_BLOB_M2 = 8.0


def goal_where_likely(probs, likelihood, observed, goals, resolution: float, threshold: float = 0.5) -> np.ndarray:
    """probs with the goal layers cleared in unobserved cells whose goal likelihood is below
    GOAL_DRAW_MIN_LIKELIHOOD, and in every blob (8-connected unobserved cells above threshold) of a
    goal layer larger than GOAL_DRAW_MAX_BLOB_M2. Goal conditioning pulls the transformer towards
    drawing the goal all over unseen space: on a robot's maps of the val floors the goal it drew
    covered whole unseen regions and bands along the outside of seen walls, a quarter of it near a
    goal; a hidden object in a half-observed window is drawn as an object-sized blob (objmask50's
    sSR)."""
    probs = probs.copy()
    max_cells = GOAL_DRAW_MAX_BLOB_M2 / (resolution * resolution)
    unlikely = ~observed & (likelihood < GOAL_DRAW_MIN_LIKELIHOOD)
    for g in goals:
        probs[g][unlikely] = 0.0
        blobs, n = ndimage.label(~observed & (probs[g] > threshold), structure=np.ones((3, 3), bool))
        if n:
            big = np.bincount(blobs.ravel(), minlength=n + 1) > max_cells
            big[0] = False
            probs[g][big[blobs]] = 0.0
    return probs


def windows_with_prior(house_prior, source: str, probs, likelihood, layers, observed, goals, house_map=None):
    """224 x 224 windows (as predict and eval complete them: probs (N, 16, 224, 224), likelihood,
    layers and observed, goals (N,)) finished as MapCompleter finishes a map: with house_map, each
    window's unseen cells decided with the house-scale completion of that window; each window with a
    goal takes the goal prior in its unobserved cells (with_prior) and has its goal drawn only where
    likely (goal_where_likely). Without a prior (house_prior None) or with source 'marginal', the
    likelihood and goal layers are left as they are. -> (probs, likelihood), changed in place."""
    with_goal_prior = house_prior is not None and source != 'marginal'
    if not with_goal_prior and house_map is None:
        return probs, likelihood
    for i, goal in enumerate(goals):
        labels = np.where(observed[i], layers_to_labels(np.asarray(layers[i], np.float32)), -1)
        if house_map is not None and not observed[i].all():
            probs[i] = house_map.complete(np.asarray(probs[i], np.float32), labels, observed[i], RESOLUTION_M,
                                          (int(goal),) if goal >= 1 else ())
        if goal < 1 or not with_goal_prior:
            continue
        prior = house_prior.probabilities(labels, (int(goal),), RESOLUTION_M)
        likelihood[i] = with_prior(source, prior, likelihood[i], observed[i])
        probs[i] = goal_where_likely(np.asarray(probs[i], np.float32), likelihood[i], observed[i], (int(goal),),
                                     RESOLUTION_M)
    return probs, likelihood


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


class _Setting:
    """A numeric setting checked on every assignment against its range in fastmap_ros.settings
    (or the range given)."""

    def __init__(self, kind, name, what, lo=None, hi=None):
        spec = settings.BY_NAME.get(name)
        self.kind, self.what = kind, what
        self.lo, self.hi = (spec.lo, spec.hi) if spec else (lo, hi)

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

    overlap = _Setting(float, 'window_overlap', 'window overlap')
    smoothing = _Setting(float, 'likelihood_smoothing', 'likelihood smoothing (cells)')
    max_cells = _Setting(int, 'max_cells', 'max_cells')
    threshold = _Setting(float, 'threshold', 'label threshold', 0.0, 1.0)

    def __init__(self, model: FastMap = None, *, model_path: str = None, threads: int = None,
                 backend: str = None, use_context: bool = settings.default('context_decoder'),
                 overlap: float = settings.default('window_overlap'),
                 smoothing: float = settings.default('likelihood_smoothing'),
                 publish_layers: bool = settings.default('publish_layers'),
                 max_cells: int = settings.default('max_cells'),
                 threshold: float = 0.5, reuse_windows: bool = settings.default('reuse_windows'),
                 likelihood: str = settings.default('goal_likelihood'),
                 house_completion: bool = settings.default('house_completion'),
                 background: bool = False, on_backend=None):
        """model: an already loaded FastMap (its use_context is left as it is); else one is loaded
        from model_path with threads, backend and use_context. background, on_backend: as FastMap's
        (prepare an ORT backend without waiting for it). reuse_windows: keep the previous map's
        windows and recompute only those whose input changed (tiling.WindowCache; same results).
        likelihood: the goal likelihood's source in unobserved space (settings.GOAL_LIKELIHOODS).
        house_completion: unseen cells away from what was seen take the model's house-scale
        completion (runtime/house_map.py), where it has one."""
        self.model = model if model is not None else FastMap(
            model_path or None, threads=threads, backend=backend, background=background,
            on_backend=on_backend, use_context=use_context)
        self.overlap = overlap
        self.smoothing = smoothing
        self.publish_layers = bool(publish_layers)
        self.max_cells = max_cells
        self.threshold = threshold
        self.window_cache = WindowCache() if reuse_windows else None
        # the goal prior with the last map's result kept: a goal change or a map sent again is free
        self.house_prior = house_prior_of(self.model)
        self.house_map = house_map_of(self.model)
        self.house_completion = bool(house_completion)
        self.likelihood = likelihood

    @property
    def likelihood(self) -> str:
        return self._likelihood

    @likelihood.setter
    def likelihood(self, value: str):
        self._likelihood = settings.BY_NAME['goal_likelihood'].check(value)

    @property
    def likelihood_in_use(self) -> str:
        """The source the goal likelihood comes from: marginal where the model has no prior."""
        return self.likelihood if self.model.prior is not None else 'marginal'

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
        return self._complete(*self._label_inputs(labels, info, goals), t0)

    def _label_inputs(self, labels, info, goals) -> tuple:
        """A checked label grid as (layers float32, observed, info, goals, input labels int8)."""
        labels = np.asarray(labels)
        self._check_geometry(info, labels.shape)
        goals = self.check_goals(goals)
        layers, observed = labels_to_layers(labels, self.num_layers)
        return layers.astype(np.float32), observed, info, goals, np.asarray(labels, np.int8)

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

    def complete_layer_msgs(self, msgs, goals=(), names=None) -> CompletionResult:
        """msgs: one layer grid per layer, in layer order, sharing geometry and stamp; names: their
        topics, for the errors."""
        t0 = time.perf_counter()
        probs, observed, info = stack_layer_grids(list(msgs), self.num_layers, self.max_cells, names)
        result = self.complete_layer_probs(probs, observed, info, goals)
        result.timings['adapters_ms'] += _ms(t0) - result.timings['total_ms']
        result.timings['total_ms'] = _ms(t0)
        return result

    def complete_occupancy_msgs(self, grid_msg, layer_msgs: dict, goals=(), *, free_thresh: float = 0.25,
                                occupied_thresh: float = 0.65, names: dict = None) -> CompletionResult:
        """A robot stack's maps (msg_adapters.occupancy_input): an occupancy grid for the geometry
        and {layer index: category grid} for any subset of the layers, each resampled into the
        occupancy grid's cells; names: {'map' or layer index: topic} for the errors."""
        t0 = time.perf_counter()
        labels, info = occupancy_to_labels(grid_msg, layer_msgs, self.num_layers, free_thresh=free_thresh,
                                           occupied_thresh=occupied_thresh, threshold=self.threshold,
                                           max_cells=self.max_cells, names=names)
        result = self.complete_labels(labels, info, goals)
        result.timings['adapters_ms'] += _ms(t0) - result.timings['total_ms']
        result.timings['total_ms'] = _ms(t0)
        return result

    def complete_labels_many(self, maps) -> list:
        """Several label grids in shared model batches (a simulation's episodes): maps is a list of
        (labels, info, goals) as complete_labels' arguments; -> one CompletionResult each, in order
        (its timings are those of the whole call)."""
        t0 = time.perf_counter()
        inputs = [self._label_inputs(labels, info, goals) for labels, info, goals in maps]
        t_model = time.perf_counter()
        outputs = complete_maps(self.model, [(a[0], a[1], a[2].resolution, a[3]) for a in inputs],
                                overlap=self.overlap)
        model_ms = _ms(t_model)
        return [self._finish(probs, likelihood, *a, t0, model_ms) for (probs, likelihood), a in zip(outputs, inputs)]

    # --- the completion ------------------------------------------------------------------------
    def _complete(self, layers, observed, info, goals, input_labels, t0) -> CompletionResult:
        t_model = time.perf_counter()
        probs, likelihood = complete_map(self.model, layers, observed, info.resolution,
                                         goals=goals, overlap=self.overlap, cache=self.window_cache)
        return self._finish(probs, likelihood, layers, observed, info, goals, input_labels, t0, _ms(t_model))

    @property
    def house_in_use(self) -> bool:
        """Whether unseen cells take the house-scale completion (on, and the model has one)."""
        return self.house_completion and self.house_map is not None

    def _finish(self, probs, likelihood, layers, observed, info, goals, input_labels, t0, model_ms):
        t_post = time.perf_counter()
        if self.house_in_use and not observed.all():
            # the unseen cells decided with the house-scale completion, which sees the whole map
            probs = self.house_map.complete(probs, input_labels, observed, info.resolution, goals)
        source = self.likelihood_in_use
        if goals and source != 'marginal':
            # the house-scale prior sees the whole map: unobserved cells take it (or its geometric
            # mean with the per-window marginal); observed cells keep what was seen
            prior = self.house_prior.probabilities(np.where(observed, input_labels, -1), goals, info.resolution)
            likelihood = with_prior(source, prior, likelihood, observed)
        if goals and self.smoothing > 0:
            # spread the likelihood into unobserved space; observed cells keep their known value
            likelihood = np.where(observed, likelihood, smooth(likelihood, self.smoothing))
        if goals and source != 'marginal':
            probs = goal_where_likely(probs, likelihood, observed, goals, info.resolution, self.threshold)
        labels = layers_to_labels(probs, threshold=self.threshold)
        labels = np.where(observed, input_labels, labels).astype(np.int8)
        goal_percent = probs_to_percent(likelihood)
        layer_percent = probs_to_percent(probs) if self.publish_layers else None
        post_ms = _ms(t_post)
        total = _ms(t0)
        timings = {'adapters_ms': total - model_ms, 'model_ms': model_ms,
                   'post_ms': post_ms, 'total_ms': total}
        return CompletionResult(labels, goal_percent, layer_percent, info, goals, observed, timings,
                                goal_probability=likelihood if goals else None,
                                floor_percent=probs_to_percent(probs[FLOOR_LAYER]))
