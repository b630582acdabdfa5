"""The `completer` node: completes partial semantic maps with FastMap as they arrive.

Subscribes a label grid (nav_msgs/OccupancyGrid, default /fastmap/semantic_map) or, with
input_format:=layers, one percent grid per layer (/fastmap/semantic_map/<layer>, synchronised by
header stamp), and a goal string (/fastmap/goal). Publishes, latched, with the input's header and
geometry: /fastmap/completed_map (labels), /fastmap/goal_likelihood (0..100), optionally
/fastmap/completed_map/<layer>; plus /fastmap/layers (the label convention, JSON) and /diagnostics.
Service /fastmap/complete (nav_msgs/srv/GetMap) completes the latest map with the current goal now.

All numeric work is fastmap_ros.completion.completer.MapCompleter; this file is transport only. Inference runs
in one worker thread: callbacks only hand maps over (latest wins; a replaced map counts as dropped).
Spin the node with make_executor() (a SingleThreadedExecutor): rclpy's MultiThreadedExecutor delayed
the delivery of 224 x 224 maps by 2 to 740 ms (median 50) on 2 cores, the single-threaded one by
about 1 ms. The service is a coroutine that awaits the worker, so it never blocks the executor.
It and the worker's wake-up guard condition live in a reentrant callback group of their own: a
pending coroutine holds its callback group, and rclpy's executor leaves every entity of a held
mutually exclusive group out of its wait set, so in the node's default group a waiting service call
would hide the map subscriptions, the timer and the wake-up itself, and the executor would wait
for good.
"""
import dataclasses
import array
import json
import math
import os
import sys
import threading
import time
import traceback

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.logging import get_logger
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Image
from std_msgs.msg import String

from msg_adapters import MapFormatError

from fastmap_ros import settings
from fastmap_ros.completion.colors import labels_to_rgb, percent_to_rgb
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.completion.goal_pose import cell_to_world, plan_for_result, ScoreWeights, SETTING_FIELDS
from fastmap_ros.completion.goals import format_goal, GoalError, parse_goal
from fastmap_ros.completion.layer_sets import LayerSets
from fastmap_ros.completion.topics import COMPLETED_MAP, layer_topic_name, layer_topics, layers_description

DURABILITIES = {'volatile': DurabilityPolicy.VOLATILE,
                'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}
WARN_THROTTLE_S = 2.0  # one log line per kind of bad input (or repeated error) in this time
ERROR_REPEAT_S = 10.0  # a repeated worker error (traceback logged once) is logged again after this
MAX_KNOWN_ERRORS = 64  # worker errors whose traceback has been logged, remembered
STOP_WAIT_S = 1.0  # on stop, how long to wait for a running completion (its result is discarded)
LEVEL_NAMES = {DiagnosticStatus.OK: 'OK', DiagnosticStatus.WARN: 'WARN',
               DiagnosticStatus.ERROR: 'ERROR'}

OUTPUT_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _describe(description, *, int_range=None, float_range=None, read_only=True):
    d = ParameterDescriptor(description=description, read_only=read_only)
    if int_range:
        d.integer_range = [IntegerRange(from_value=int_range[0], to_value=int_range[1], step=1)]
    if float_range:
        d.floating_point_range = [FloatingPointRange(from_value=float(float_range[0]),
                                                     to_value=float(float_range[1]), step=0.0)]
    return d


def describe(setting: settings.Setting) -> ParameterDescriptor:
    """The parameter descriptor of a setting: its help (and choices), its range, read-only unless
    the node applies it at runtime."""
    text = setting.help + (f' One of: {", ".join(setting.choices)}.' if setting.choices else '')
    bounds = (setting.lo, setting.hi) if setting.lo is not None else None
    is_float = isinstance(setting.default, float)
    return _describe(text, int_range=None if is_float else bounds, float_range=bounds if is_float else None,
                     read_only=not setting.runtime)


@dataclasses.dataclass
class _Job:
    kind: str  # 'labels': payload is one OccupancyGrid; 'layers': a list, one per layer
    payload: object
    stamp: tuple
    received: float  # time.monotonic() of arrival (or of the re-completion request)
    fresh: bool = True  # a newly received map (replacing it before completion drops a map)


class _Throttle:
    """Log lines per key (a kind of problem): the first one at once, then at most one per period;
    thread-safe. Keys are remembered in insertion order, at most MAX_KNOWN_ERRORS of them."""

    def __init__(self, clock=time.monotonic):
        self._clock = clock  # seconds, monotonic (tests give a clock of their own)
        self._lock = threading.Lock()
        self._last = {}  # key -> [monotonic time of the last line, occurrences not logged since]
        self._tracebacks = {}  # keys whose traceback was logged (an ordered set)

    def ready(self, key, period=WARN_THROTTLE_S):
        """-> None: stay quiet; else the number of occurrences not logged since the last line."""
        now = self._clock()
        with self._lock:
            entry = self._last.get(key)
            if entry is not None and now - entry[0] < period:
                entry[1] += 1
                return None
            self._last.pop(key, None)
            self._last[key] = [now, 0]
            while len(self._last) > MAX_KNOWN_ERRORS:
                del self._last[next(iter(self._last))]
            return entry[1] if entry is not None else 0

    def first(self, key) -> bool:
        """True the first time a key is seen (its traceback is to be logged)."""
        with self._lock:
            if key in self._tracebacks:
                return False
            self._tracebacks[key] = None
            while len(self._tracebacks) > MAX_KNOWN_ERRORS:
                del self._tracebacks[next(iter(self._tracebacks))]
            return True


def _suppressed(count) -> str:
    return f' ({count} more since the last such line)' if count else ''


def _error_key(e: BaseException) -> tuple:
    """What makes two worker errors 'the same': exception type and where it was raised."""
    frames = traceback.extract_tb(e.__traceback__)
    where = (frames[-1].filename, frames[-1].lineno) if frames else ('', 0)
    return (type(e).__name__,) + where


def make_executor(context=None) -> SingleThreadedExecutor:
    """The executor to spin a CompleterNode with (see the module's docstring for why single)."""
    return SingleThreadedExecutor(context=context)


class StartupTimeout(TimeoutError):
    """The worker thread did not finish building the completer (loading the model) in time."""


class CompleterNode(Node):
    # loading the shipped model takes about 2 s on 2 cores; a build still running after this is
    # stuck (a hung file system, a starved CPU), and start-up fails with one line instead of waiting
    STARTUP_TIMEOUT_S = 300.0

    def __init__(self, node_name: str = 'completer', *, model=None, **kwargs):
        """model: an already loaded fastmap_ros.runtime.inference.FastMap to use instead of model_path
        (tests share one); kwargs go to rclpy.node.Node (parameter_overrides, context, ...)."""
        super().__init__(node_name, **kwargs)
        p = self._declare_startup_parameters()
        self._owns_model = model is None
        self.completer = self._start_worker(lambda: MapCompleter(
            model, model_path=p['model_path'] or None, threads=p['threads'], backend=p['backend'],
            use_context=p['context_decoder'], overlap=p['window_overlap'],
            smoothing=p['likelihood_smoothing'], publish_layers=p['publish_layers'],
            max_cells=p['max_cells'], reuse_windows=p['reuse_windows'], background=True,
            on_backend=self._on_backend))
        try:
            self._set_up(p)
        except BaseException:
            self._abandon.set()  # the worker thread ends without serving
            self._go.set()
            raise
        self._go.set()

    def _start_worker(self, build):
        """Start the worker thread, build the completer in it (build()) and return it; the worker
        then waits for self._go before it serves maps. Why there: OpenMP keeps a thread team for each
        thread that ran parallel work, and once the main thread had one (from loading the model),
        every model call in the worker ran about 2x slower on 2 cores (docs/BENCHMARKS.md). So all
        of torch's multi-threaded work happens in this one thread, loading included."""
        built, ready = {}, threading.Event()
        self._go, self._abandon = threading.Event(), threading.Event()

        def run():
            try:
                built['completer'] = build()
            except BaseException as e:  # noqa: BLE001 - re-raised in the constructor
                built['error'] = e
                return
            finally:
                ready.set()
            self._go.wait()
            if not self._abandon.is_set():
                self._work()

        self._worker = threading.Thread(target=run, name='fastmap_worker', daemon=True)
        self._worker.start()
        if not ready.wait(self.STARTUP_TIMEOUT_S):
            self._abandon.set()  # should the build finish after all, the worker ends without serving
            self._go.set()
            raise StartupTimeout(f'the worker thread did not load the model in {self.STARTUP_TIMEOUT_S:g} s')
        if 'error' in built:
            raise built['error']
        return built['completer']

    def _set_up(self, p):
        model = self.completer.model
        model.use_context = p['context_decoder']
        names = self.declare_parameter(
            'layer_names', list(model.layer_names),
            _describe('Layer names, in layer order (default: the model\'s); they name the layer '
                      'topics and the goal categories.')).value
        if len(names) != len(model.layer_names):
            raise ValueError(f'layer_names has {len(names)} names, the model has '
                             f'{len(model.layer_names)} layers')
        self.layer_names = tuple(names)
        self.input_format = p['input_format']
        self._lock = threading.Condition()
        self._goals = tuple(parse_goal(p['goal'], self.layer_names))
        self._pending = None
        self._last_job = None
        self._waiters = []
        self._stop = False
        self._layer_sets = LayerSets(len(self.layer_names), p['max_partial_sets'])
        self._stats = {'maps_completed': 0, 'maps_dropped': 0, 'layer_sets_incomplete': 0,
                       'bad_inputs': 0, 'errors': 0}
        self._level, self._message = DiagnosticStatus.OK, 'waiting for a map'
        self._timings = {}
        self._latency_ms = float('nan')
        self._throttle = _Throttle()

        prefix = p['output_prefix'].rstrip('/')
        self._out = lambda name: f'{prefix}/{name}' if prefix else name
        self._outputs = {COMPLETED_MAP: self.create_publisher(
            OccupancyGrid, self._out(COMPLETED_MAP), OUTPUT_QOS)}
        self._outputs['goal_likelihood'] = self.create_publisher(
            OccupancyGrid, self._out('goal_likelihood'), OUTPUT_QOS)
        if self.completer.publish_layers:
            for name in self.layer_names:
                topic = f'{COMPLETED_MAP}/{layer_topic_name(name)}'
                self._outputs[topic] = self.create_publisher(
                    OccupancyGrid, self._out(topic), OUTPUT_QOS)
        self._layers_pub = self.create_publisher(String, self._out('layers'), OUTPUT_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._guidance = {}  # goal_pose, frontiers, the images: topic -> publisher
        if p['publish_goal_pose']:
            self._guidance['goal_pose'] = self.create_publisher(PoseStamped, self._out('goal_pose'), OUTPUT_QOS)
            self._guidance['frontiers'] = self.create_publisher(PoseArray, self._out('frontiers'), OUTPUT_QOS)
        if p['publish_images']:
            for name in (COMPLETED_MAP, 'goal_likelihood'):
                self._guidance[f'{name}/image'] = self.create_publisher(Image, self._out(f'{name}/image'), OUTPUT_QOS)
        self._weights = ScoreWeights().with_settings(p)
        self._robot = None  # (frame_id, x, y) of the latest robot pose
        self.create_subscription(PoseStamped, p['robot_pose_topic'], self._on_robot_pose, 10)

        input_qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                               reliability=ReliabilityPolicy.RELIABLE,
                               durability=DURABILITIES[p['input_durability']])
        if self.input_format == 'labels':
            self._input_topics = [p['input_topic']]
            self.create_subscription(OccupancyGrid, p['input_topic'], self._on_labels, input_qos)
        else:
            self._input_topics = layer_topics(p['input_topic'], self.layer_names)
            for index, topic in enumerate(self._input_topics):
                self.create_subscription(OccupancyGrid, topic,
                                         lambda msg, i=index: self._on_layer(i, msg), input_qos)
        self._goal_topic = p['goal_topic']
        self.create_subscription(String, p['goal_topic'], self._on_goal, 10)
        # a group of their own (see the module's docstring): calls wait for the worker while maps,
        # goals and the timer go on in the default group; several calls may wait at once
        service_group = ReentrantCallbackGroup()
        self.create_service(GetMap, self._out('complete'), self._on_complete,
                            callback_group=service_group)
        # the worker triggers this after answering service calls: it wakes the executor, which
        # then resumes the waiting _on_complete coroutines
        self._wake = self.create_guard_condition(lambda: None, callback_group=service_group)
        self.create_timer(1.0, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._layers_pub.publish(String(data=json.dumps(layers_description(self.layer_names))))
        inputs_text = (p['input_topic'] if self.input_format == 'labels'
                       else f'{p["input_topic"]}/<layer> ({len(self._input_topics)} layer grids)')
        outputs = ', '.join([self._out(COMPLETED_MAP), self._out('goal_likelihood')]
                            + ([self._out(COMPLETED_MAP + '/<layer>')]
                               if self.completer.publish_layers else [])
                            + [self._out(name) for name in self._guidance]
                            + [self._out('layers'), '/diagnostics'])
        preparing = (f' (preparing {model.preparing} in the background)'
                     if model.preparing else '')
        self.get_logger().info(
            f'model {model.name} ({model.size_bytes / 1e6:.1f} MB, {model.num_params:,} params), '
            f'backend={model.backend}{preparing}, decoder={self._decoder_name()}, threads={p["threads"]}; '
            f'input {self.input_format} on {inputs_text} '
            f'({p["input_durability"]}), goal on {self._goal_topic} '
            f'(now {format_goal(self._goals, self.layer_names) or "none"}); '
            f'output {outputs}; service {self._out("complete")}')

    def _on_backend(self, name):
        """The background preparation of the backend finished (called from its thread)."""
        self.get_logger().info(f'backend={name} from now on')

    def output_topic(self, name: str) -> str:
        """Full name of an output topic or service, e.g. 'completed_map' -> '/fastmap/completed_map'."""
        return self._out(name)

    @property
    def output_names(self) -> list:
        """Output grid topics relative to output_prefix (completed_map, goal_likelihood, ...)."""
        return list(self._outputs)

    @property
    def goal_text(self) -> str:
        """The current goal as a normalised string ('' = none)."""
        with self._lock:
            return format_goal(self._goals, self.layer_names)

    # --- parameters -----------------------------------------------------------------------------
    def _declare_startup_parameters(self) -> dict:
        """Every setting of fastmap_ros.settings as a parameter; -> name: value, each checked."""
        values = {}
        for spec in settings.SETTINGS:
            value = self.declare_parameter(spec.name, spec.default, describe(spec)).value
            values[spec.name] = spec.check(value)
        return values

    def _on_set_parameters(self, params):
        try:
            for param in params:  # every value checked before any is applied (ranges, choices, goals)
                if param.name in settings.BY_NAME:
                    settings.BY_NAME[param.name].check(param.value)
                if param.name == 'goal':
                    parse_goal(param.value, self.layer_names)
            for param in params:
                if param.name == 'goal':
                    self._set_goal(param.value)
                elif param.name == 'window_overlap':
                    self.completer.overlap = param.value
                elif param.name == 'likelihood_smoothing':
                    self.completer.smoothing = param.value
                elif param.name == 'context_decoder':
                    self.completer.model.use_context = bool(param.value)
                elif param.name in SETTING_FIELDS:
                    self._weights = self._weights.with_settings({param.name: param.value})
        except (GoalError, ValueError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    # --- inputs ------------------------------------------------------------------------------------
    def _warn(self, key, status, line):
        """A problem with the input: diagnostics WARN with `status` (published now), the stat
        bad_inputs counted, and `line` logged, throttled per key."""
        with self._lock:
            self._stats['bad_inputs'] += 1
            self._level, self._message = DiagnosticStatus.WARN, status
        count = self._throttle.ready(key)
        if count is not None:
            self.get_logger().warning(line + _suppressed(count))
        self.publish_diagnostics()

    def _submit(self, job):
        with self._lock:
            if self._pending is not None and self._pending.fresh:
                self._stats['maps_dropped'] += 1
            self._pending = job
            self._lock.notify_all()

    def _on_labels(self, msg):
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        self._submit(_Job('labels', msg, stamp, time.monotonic()))

    def _on_layer(self, index, msg):
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        n = len(self.layer_names)
        with self._lock:
            complete = self._layer_sets.add(index, msg)
            dropped = self._layer_sets.dropped
            self._stats['layer_sets_incomplete'] += len(dropped)
        if complete:
            self._submit(_Job('layers', complete, stamp, time.monotonic()))
        elif dropped:  # a publisher that stamps the layer grids of one map alike never gets here
            old, have = dropped[-1]
            problem = (f'layer grids with different stamps: dropped an incomplete layer set '
                       f'(stamp {old}, {have} of {n} layers); all {n} layer grids of one map '
                       'must carry the same header stamp')
            self._warn('layer_stamps', f'bad input: {problem}', problem)

    def _on_goal(self, msg):
        try:
            if '\ufffd' in msg.data:  # what rclpy makes of bytes that are not UTF-8
                raise GoalError(f'goal string is not valid UTF-8: {msg.data[:40]!r}')
            self._set_goal(msg.data)
        except GoalError as e:
            kept = self.goal_text or 'none'
            self._warn('goal', f'goal rejected: {e}', f'goal rejected ({e}); keeping goal: {kept}')

    def _set_goal(self, text):
        goals = tuple(parse_goal(text, self.layer_names))
        with self._lock:
            changed = goals != self._goals
            self._goals = goals
            if changed and self._pending is None and self._last_job is not None:
                # re-complete the latest map so the likelihood follows the goal at once
                self._pending = dataclasses.replace(self._last_job, received=time.monotonic(),
                                                    fresh=False)
                self._lock.notify_all()
        if changed:
            self.get_logger().info(f'goal: {format_goal(goals, self.layer_names) or "none"}')
        self.publish_diagnostics()

    async def _on_complete(self, request, response):
        with self._lock:
            have_map = self._pending is not None or self._last_job is not None
            if have_map:
                waiter = Future()
                self._waiters.append(waiter)
                self._lock.notify_all()
        if not have_map:
            problem = (f'{self._out("complete")} called before any valid map arrived on '
                       f'{", ".join(self._input_topics[:2])}'
                       f'{", ..." if len(self._input_topics) > 2 else ""}; returned an empty grid')
            self._warn('service', problem, problem)
            return response
        msg = await waiter  # the worker answers every waiter, also when it stops
        if msg is not None:
            response.map = msg
        return response

    def _on_robot_pose(self, msg):
        with self._lock:
            self._robot = (msg.header.frame_id, msg.pose.position.x, msg.pose.position.y)

    # --- worker --------------------------------------------------------------------------------------
    def _work(self):
        while True:
            with self._lock:
                self._lock.wait_for(lambda: self._stop or self._pending or self._waiters)
                if self._stop:
                    break
                job = self._pending or self._last_job
                self._pending = None
                waiters, self._waiters = self._waiters, []
                goals = self._goals
            msgs = self._complete(job, goals) if job is not None else None
            self._answer(waiters, msgs[COMPLETED_MAP] if msgs else None)
        with self._lock:
            waiters, self._waiters = self._waiters, []
        self._answer(waiters, None)

    def _answer(self, waiters, msg):
        if not waiters:
            return
        for waiter in waiters:
            waiter.set_result(msg)
        try:
            self._wake.trigger()
        except Exception:  # guard condition gone during shutdown: nobody is waiting any more
            pass

    def _complete(self, job, goals):
        """Complete one job and publish its outputs; -> output messages, or None on failure."""
        try:
            if job.kind == 'labels':
                result = self.completer.complete_label_msg(job.payload, goals)
            else:
                result = self.completer.complete_layer_msgs(job.payload, goals)
            msgs = result.messages(OccupancyGrid, self.layer_names)
            for topic, msg in msgs.items():
                self._outputs[topic].publish(msg)
        except (MapFormatError, GoalError) as e:
            self._warn(type(e).__name__, f'bad input: {e}',
                       f'dropped a bad input map (stamp {job.stamp}): {e}')
            return None
        except Exception as e:  # keep going: the next map may well work
            if self._stop or not self.context.ok():
                return None  # shutting down under a running completion: nothing to report
            self._report_error(job, e)
            return None
        with self._lock:
            self._last_job = dataclasses.replace(job, fresh=False)
            self._stats['maps_completed'] += 1
            self._latency_ms = (time.monotonic() - job.received) * 1e3
            self._timings = result.timings
            self._level, self._message = DiagnosticStatus.OK, 'ok'
        try:  # after _last_job is set: a goal that changes meanwhile re-completes this map
            self._publish_guidance(result, msgs[COMPLETED_MAP].header)
        except Exception as e:  # the grids are out; report it and go on
            if not self._stop and self.context.ok():
                self._report_error(job, e)
        self.publish_diagnostics()
        return msgs

    def _publish_guidance(self, result, header):
        """The goal pose, the ranked frontiers and the images of one completion (what is switched on);
        their cost goes into the result's timings (goal_pose_ms, images_ms)."""
        t0 = time.perf_counter()
        if 'goal_pose' in self._guidance and result.goals:
            with self._lock:
                robot, weights = self._robot, self._weights
            if robot is not None and robot[0] and header.frame_id and robot[0] != header.frame_id:
                self._warn('robot_frame', 'robot pose frame differs from the map frame',
                           f'robot pose in frame {robot[0]!r}, the map is in {header.frame_id!r}: '
                           'ranking without it (no tf lookup)')
                robot = None
            plan = plan_for_result(result, robot[1:] if robot else None, weights)
            poses = PoseArray(header=header, poses=[self._pose(result.info, c) for c in plan.candidates])
            self._guidance['frontiers'].publish(poses)
            if plan.pose is not None:
                self._guidance['goal_pose'].publish(PoseStamped(header=header, pose=self._pose(result.info, plan.pose)))
            result.timings['goal_pose_ms'] = (time.perf_counter() - t0) * 1e3
        t0 = time.perf_counter()
        for name, grid, colour in ((COMPLETED_MAP, result.labels, labels_to_rgb),
                                   ('goal_likelihood', result.goal_percent, percent_to_rgb)):
            if f'{name}/image' in self._guidance:
                rgb = colour(grid[::-1])  # image row 0 is the top: the map's far edge (north up)
                self._guidance[f'{name}/image'].publish(Image(
                    header=header, height=rgb.shape[0], width=rgb.shape[1], encoding='rgb8',
                    step=3 * rgb.shape[1], data=array.array('B', rgb.tobytes())))
        if 'completed_map/image' in self._guidance or 'goal_likelihood/image' in self._guidance:
            result.timings['images_ms'] = (time.perf_counter() - t0) * 1e3

    @staticmethod
    def _pose(info, candidate) -> Pose:
        x, y, yaw = cell_to_world(info, candidate.row, candidate.col, candidate.yaw)
        pose = Pose()
        pose.position.x, pose.position.y = x, y
        pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        return pose

    def _report_error(self, job, e):
        """Diagnostics ERROR; the traceback logged the first time this error occurs, repeats of
        it as one short line at most every ERROR_REPEAT_S."""
        what = f'{type(e).__name__}: {e}'
        with self._lock:
            self._stats['errors'] += 1
            self._level, self._message = DiagnosticStatus.ERROR, f'completion failed: {what}'
        key = _error_key(e)
        if self._throttle.first(key):
            self._throttle.ready(key, ERROR_REPEAT_S)
            self.get_logger().error(f'completion failed (stamp {job.stamp}):\n'
                                    f'{traceback.format_exc()}')
        else:
            count = self._throttle.ready(key, ERROR_REPEAT_S)
            if count is not None:
                self.get_logger().error(f'completion failed again (stamp {job.stamp}): {what} '
                                        f'(traceback logged before){_suppressed(count)}')
        self.publish_diagnostics()

    # --- diagnostics --------------------------------------------------------------------------------
    def _decoder_name(self) -> str:
        return 'context' if self.completer.model.context_active else 'patch'

    def diagnostics_values(self) -> dict:
        with self._lock:
            values = {'latency_ms': f'{self._latency_ms:.1f}',
                      **{k: f'{v:.1f}' for k, v in self._timings.items()},
                      **{k: str(v) for k, v in self._stats.items()},
                      'model': self.completer.model.name,
                      'backend': self.completer.model.backend,
                      'decoder': self._decoder_name(),
                      'goal': format_goal(self._goals, self.layer_names),
                      'input_format': self.input_format}
        return values

    def publish_diagnostics(self):
        if not self.context.ok():
            return
        values = self.diagnostics_values()
        with self._lock:
            level, message = self._level, self._message
        status = DiagnosticStatus(level=level, name=f'fastmap_ros: {self.get_name()}',
                                  message=message, hardware_id='fastmap_ros',
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        try:
            self._diag_pub.publish(array)
        except Exception:  # publisher gone during shutdown
            pass

    def destroy_node(self):
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        if self._owns_model:
            self.completer.model.cancel_preparation()
        if self._worker.is_alive() and threading.current_thread() is not self._worker:
            # a long completion (a large map) is not waited for: its result would be discarded
            self._worker.join(timeout=STOP_WAIT_S)
            if self._worker.is_alive():
                # after a signal the context is shut down, and a node logger would fail to publish
                # to /rosout ("publisher's context is invalid"): a logger of its own, console only
                logger = (self.get_logger() if self.context.ok()
                          else get_logger(f'{self.get_name()}.stop'))
                logger.info('stopping during a completion; its result is discarded')
        return super().destroy_node()

    @property
    def completing(self) -> bool:
        """The worker thread is still running (after destroy_node: inside an abandoned completion)."""
        return self._worker.is_alive()


def main(args=None):
    rclpy.init(args=args)
    node = executor = None
    try:
        try:
            node = CompleterNode()
        except Exception as e:  # configuration or model file errors: say why, no traceback
            get_logger('completer').fatal(f'cannot start: {type(e).__name__}: {e}')
            if isinstance(e, StartupTimeout):
                # the worker may still be inside torch: no interpreter shutdown under it (see below)
                rclpy.try_shutdown()
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(1)
            return 1
        executor = make_executor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if node is not None and node.completing:
        # a normal interpreter exit would run C++ static destructors under the worker's running
        # torch ops (std::terminate, SIGABRT); the ROS entities are gone already
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0


if __name__ == '__main__':
    sys.exit(main())
