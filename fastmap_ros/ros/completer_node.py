"""The `completer` node: completes partial semantic maps with FastMap as they arrive.

Subscribes a label grid (nav_msgs/OccupancyGrid, default /fastmap/semantic_map) or, with
input_format:=layers, one percent grid per layer (/fastmap/semantic_map/<layer>, synchronised by
header stamp), or with input_format:=occupancy an occupancy grid (/map) and category grids for any
subset of the layers (ros/map_inputs.py); a goal string (/fastmap/goal) and the robot's pose
(ros/robot_pose.py). Publishes, latched, with the input's header and
geometry: /fastmap/completed_map (labels), /fastmap/goal_likelihood (0..100), optionally
/fastmap/completed_map/<layer>; plus /fastmap/layers (the label convention, JSON) and /diagnostics.
Service /fastmap/complete (nav_msgs/srv/GetMap) completes the latest map with the current goal now.

All numeric work is fastmap_ros.completion.completer.MapCompleter; this file wires the transport:
lifecycle, parameters, the worker thread, publishing the grids and diagnostics; the guidance outputs
are ros/guidance.py's, the log lines ros/logs.py's. Inference runs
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
import faulthandler
import json
import logging
import math
import os
import sys
import threading
import time
import traceback

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from nav_msgs.srv import GetMap
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.logging import get_logger
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import String

from msg_adapters import fill_grid, GridInfo, labels_to_occupancy, MapFormatError

from fastmap_ros import settings
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.completion.goal_pose import plan_for_result, SETTING_FIELDS
from fastmap_ros.completion.goals import format_goal, GoalError, parse_goal
from fastmap_ros.completion.rate_monitor import RateMonitor
from fastmap_ros.completion.topics import COMPLETED_MAP, COMPLETED_OCCUPANCY, layer_topic_name, layers_description
from fastmap_ros.ros.diagnostics import DiagnosticsPublisher
from fastmap_ros.ros.guidance import GuidancePublisher
from fastmap_ros.ros.logs import ERROR_REPEAT_S, error_key, PACKAGE_LOGGER, RosLogHandler, suppressed, Throttle
from fastmap_ros.ros.map_inputs import DURABILITIES, MapInputs
from fastmap_ros.ros.robot_pose import RobotPoseSource

STOP_WAIT_S = 1.0  # on stop, how long to wait for a running completion (its result is discarded)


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


def make_executor(context=None) -> SingleThreadedExecutor:
    """The executor to spin a CompleterNode with (see the module's docstring for why single)."""
    return SingleThreadedExecutor(context=context)


def _hz(rate) -> str:
    return 'n/a' if rate is None else f'{rate:.1f}'


def warm_up(completer):
    """(side, ms) of one side x side completion with a goal and its goal pose, as the node runs them,
    on a half-seen room: the second of two rooms (the first pays one-off costs), each new to the
    caches; side is 224 cells, or less where max_cells allows no more. A twin of the completer runs
    them, so the node's own caches start empty. None where max_cells allows no 16 x 16 map."""
    side = min(224, math.isqrt(int(completer.max_cells)))
    if side < 16:
        return None
    twin = MapCompleter(completer.model, overlap=completer.overlap, smoothing=completer.smoothing,
                        publish_layers=completer.publish_layers, max_cells=completer.max_cells,
                        threshold=completer.threshold, reuse_windows=False, likelihood=completer.likelihood,
                        house_completion=completer.house_completion)
    info = GridInfo(side, side, 0.05, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0), 'map', (0, 0))
    goals = (1,) if completer.num_layers > 2 else ()
    for room in range(2):
        labels = np.full((side, side), -1, np.int8)
        labels[side // 6:side * 5 // 6, side // 10 + room:side // 2] = 1
        labels[side // 4:side // 3, side // 4:side * 2 // 5] = 2
        t0 = time.perf_counter()
        plan_for_result(twin.complete_labels(labels, info, goals), (0.1 * side * 0.05, 0.2 * side * 0.05))
        ms = (time.perf_counter() - t0) * 1e3
    return side, ms


class StartupTimeout(TimeoutError):
    """The worker thread did not finish building the completer (loading the model) in time."""


class CompleterNode(LifecycleNode):
    """A managed (lifecycle) node, as nav2's are. managed:=false (the default): it configures and
    activates itself in the constructor. managed:=true: it starts unconfigured and follows a
    lifecycle manager (nav2's lifecycle_manager, or lifecycle_msgs/srv/ChangeState calls):
    configure loads the model and creates the publishers and the service, activate subscribes the
    inputs, deactivate unsubscribes them and stops publishing, cleanup frees the model."""
    # loading the shipped model takes about 2 s on 2 cores; a build still running after this is
    # stuck (a hung file system, a starved CPU), and start-up fails with one line instead of waiting
    STARTUP_TIMEOUT_S = 300.0

    def __init__(self, node_name: str = 'completer', *, model=None, **kwargs):
        """model: an already loaded fastmap_ros.runtime.inference.FastMap to use instead of model_path
        (tests share one); kwargs go to rclpy.node.Node (parameter_overrides, context, ...)."""
        super().__init__(node_name, **kwargs)
        self._model_arg = model
        self._lock = threading.Condition()
        self.completer = None
        self._worker = None
        self._active = False
        self._entities = []  # (destroy, entity) of the configured node: publishers, service, timers
        self._inputs = []  # (destroy, entity) of the active node: subscriptions, the pose type probe
        self._configure_error = None
        self._configured = False  # configure has finished (runtime parameters apply)
        self._log_handler = RosLogHandler(self.get_logger())
        package_log = logging.getLogger(PACKAGE_LOGGER)
        if package_log.level == logging.NOTSET:
            package_log.setLevel(logging.INFO)  # its info lines (backend decisions) reach /rosout too
        package_log.addHandler(self._log_handler)
        try:
            self._managed = self._declare_startup_parameters()['managed']
            self.add_on_set_parameters_callback(self._on_set_parameters)
            if self._managed:
                self.get_logger().info('managed: unconfigured, waiting for a lifecycle manager (configure, '
                                       f'activate on {self.resolve_service_name("~/change_state")})')
            elif self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise self._configure_error or RuntimeError('configure failed')
            else:
                self.trigger_activate()
        except BaseException:
            package_log.removeHandler(self._log_handler)
            raise

    # --- lifecycle ----------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure()
        except Exception as e:  # unmanaged: the constructor raises it; managed: logged, unconfigured
            self._cleanup()
            self._configure_error = e
            if self._managed:
                self.get_logger().error(f'cannot configure: {type(e).__name__}: {e}')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate()
        if self._managed:
            self.get_logger().info('active')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self.get_logger().info('inactive: inputs unsubscribed, nothing published')
        self.publish_diagnostics()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        self.get_logger().info('unconfigured: model freed')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def _keep(self, destroy, entity, into=None):
        (self._entities if into is None else into).append((destroy, entity))
        return entity

    def _configure(self):
        p = {spec.name: spec.check(self.get_parameter(spec.name).value) for spec in settings.SETTINGS}
        model = self._model_arg
        self._owns_model = model is None

        def build():
            completer = MapCompleter(
                model, model_path=p['model_path'] or None, threads=p['threads'], backend=p['backend'],
                use_context=p['context_decoder'], overlap=p['window_overlap'],
                smoothing=p['likelihood_smoothing'], publish_layers=p['publish_layers'],
                max_cells=p['max_cells'], reuse_windows=p['reuse_windows'], likelihood=p['goal_likelihood'],
                house_completion=p['house_completion'], background=True, on_backend=self._on_backend)
            self._warmup = warm_up(completer)
            return completer
        self.completer = self._start_worker(build)
        self._set_up(p)
        self._configured = True
        self._go.set()

    def _activate(self):
        p = self._p
        self._map_inputs.start()
        goal_qos = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DURABILITIES[p['goal_durability']])
        self._keep(self.destroy_subscription, self.create_subscription(String, p['goal_topic'], self._on_goal,
                                                                       goal_qos), self._inputs)
        # subscribed as the publishers offer the pose: type (auto) and QoS (latched: LATCHED_POSE_QOS)
        self._robot.start()
        self._active = True

    def _deactivate(self):
        self._active = False
        for destroy, entity in reversed(self._inputs):
            destroy(entity)
        self._inputs = []
        self._map_inputs.stop()
        self._robot.stop()
        with self._lock:
            self._pending = None  # a map that waits is not completed
            self._level, self._message = DiagnosticStatus.OK, 'inactive'

    def _cleanup(self):
        self._configured = False
        if self._active:
            self._deactivate()
        self._stop_worker()
        for destroy, entity in reversed(self._entities):
            destroy(entity)
        self._entities = []
        self.completer = None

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
        """The configured node: parameters, publishers, the service and the timer (no subscriptions)."""
        self._p = p
        model = self.completer.model
        model.use_context = p['context_decoder']
        if not self.has_parameter('layer_names'):  # declared once: a node may be configured again
            self.declare_parameter(
                'layer_names', list(model.layer_names),
                _describe('Layer names, in layer order (default: the model\'s); they name the layer '
                          'topics and the goal categories.'))
        names = self.get_parameter('layer_names').value
        if len(names) != len(model.layer_names):
            raise ValueError(f'layer_names has {len(names)} names, the model has '
                             f'{len(model.layer_names)} layers')
        self.layer_names = tuple(names)
        self.input_format = p['input_format']
        self._goals = tuple(parse_goal(p['goal'], self.layer_names))
        self._pending = None
        self._last_job = None
        self._rejected = None  # (stamp, reason) of a map rejected after the last valid one
        self._waiters = []
        self._stop = False
        self._stats = {'maps_completed': 0, 'maps_dropped': 0, 'layer_sets_incomplete': 0,
                       'bad_inputs': 0, 'errors': 0}
        self._level, self._message = DiagnosticStatus.OK, 'waiting for a map'
        self._timings = {}
        self._latency_ms = float('nan')
        self._throttle = Throttle()
        self._rate = RateMonitor()

        def pub(*args):
            return self._keep(self.destroy_publisher, self.create_publisher(*args))

        prefix = p['output_prefix'].rstrip('/')
        self._out = lambda name: f'{prefix}/{name}' if prefix else name
        self._outputs = {COMPLETED_MAP: pub(
            OccupancyGrid, self._out(COMPLETED_MAP), OUTPUT_QOS)}
        self._outputs['goal_likelihood'] = pub(
            OccupancyGrid, self._out('goal_likelihood'), OUTPUT_QOS)
        # a standard occupancy grid of the completion, for RViz's Map display and nav2 costmaps
        self._outputs[COMPLETED_OCCUPANCY] = pub(
            OccupancyGrid, self._out(COMPLETED_OCCUPANCY), OUTPUT_QOS)
        self._occupancy = (p['occupancy_free_thresh'], p['occupancy_occupied_thresh'])
        if self._occupancy[0] > self._occupancy[1]:
            raise ValueError(f'occupancy_free_thresh ({self._occupancy[0]}) must not exceed '
                             f'occupancy_occupied_thresh ({self._occupancy[1]})')
        if self.completer.publish_layers:
            for name in self.layer_names:
                topic = f'{COMPLETED_MAP}/{layer_topic_name(name)}'
                self._outputs[topic] = pub(
                    OccupancyGrid, self._out(topic), OUTPUT_QOS)
        self._layers_pub = pub(String, self._out('layers'), OUTPUT_QOS)
        self._diagnostics = DiagnosticsPublisher(self, pub(DiagnosticArray, '/diagnostics', 10), self._throttle)
        self._robot = RobotPoseSource(self, p['robot_pose_topic'], p['robot_pose_type'],
                                      p['robot_pose_timeout_s'], self._warn, self._throttle,
                                      p['robot_base_frame'], p['transform_tolerance'])
        self._guidance = GuidancePublisher(lambda cls, name: pub(cls, self._out(name), OUTPUT_QOS), p,
                                           self.layer_names, self._robot.cell)
        self._map_inputs = MapInputs(self, p, self.layer_names, self._submit, self._warn, self._count_incomplete)
        self._goal_topic = p['goal_topic']
        # a group of their own (see the module's docstring): calls wait for the worker while maps,
        # goals and the timer go on in the default group; several calls may wait at once
        service_group = ReentrantCallbackGroup()
        self._keep(self.destroy_service, self.create_service(GetMap, self._out('complete'), self._on_complete,
                                                             callback_group=service_group))
        # the worker triggers this after answering service calls: it wakes the executor, which
        # then resumes the waiting _on_complete coroutines
        self._wake = self._keep(self.destroy_guard_condition,
                                self.create_guard_condition(lambda: None, callback_group=service_group))
        self._keep(self.destroy_timer, self.create_timer(1.0, self.publish_diagnostics))

        self._layers_pub.publish(String(data=json.dumps(layers_description(self.layer_names))))
        full = self.output_topic  # the log names topics as resolved in the node's namespace
        # relative to the output prefix, which the line names once
        outputs = ', '.join([COMPLETED_MAP, 'goal_likelihood', COMPLETED_OCCUPANCY]
                            + ([COMPLETED_MAP + '/<layer>'] if self.completer.publish_layers else [])
                            + list(self._guidance.publishers) + ['layers'])
        preparing = (f' (preparing {model.preparing} in the background)'
                     if model.preparing else '')
        # a few short lines; the model line last: once it is out, the node serves (tests wait for it)
        log = self.get_logger()
        log.info(f'inputs: {self._map_inputs.describe()}; goal on '
                 f'{self.resolve_topic_name(self._goal_topic)} ({p["goal_durability"]}; now '
                 f'{format_goal(self._goals, self.layer_names) or "none"}); robot pose on {self._robot.topic} '
                 f'({p["robot_pose_type"]})')
        log.info(f'outputs under {full("complete").rsplit("/", 1)[0]}: {outputs}; /diagnostics; '
                 f'service {full("complete")}')
        log.info(f'speed: {self._warmup_text()}')
        log.info(f'model {model.name} ({model.size_bytes / 1e6:.1f} MB, {model.num_params:,} params), '
                 f'backend={model.backend}{preparing}, decoder={self._decoder_name()}, '
                 f'goal likelihood={self.completer.likelihood_in_use}, '
                 f'house completion={"on" if self.completer.house_in_use else "off"}, threads={p["threads"]}')

    def _warmup_text(self) -> str:
        if self._warmup is None:
            return 'no warm-up map (max_cells is below 256)'
        side, ms = self._warmup
        return (f'one {side} x {side} map with a goal takes {ms:.0f} ms here: up to {1e3 / ms:.1f} maps/s '
                f'(larger maps take longer; diagnostics max_rate_hz)')

    def _on_backend(self, name):
        """The background preparation of the backend finished (called from its thread)."""
        self.get_logger().info(f'backend={name} from now on')

    def output_topic(self, name: str) -> str:
        """Full name of an output topic or service, e.g. 'completed_map' -> '/fastmap/completed_map'
        (in namespace /r1: '/r1/fastmap/completed_map')."""
        return self.resolve_topic_name(self._out(name))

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
            if not self._configured:  # configure reads the values (and checks goals)
                return SetParametersResult(successful=True)
            for param in params:
                if param.name == 'goal':
                    parse_goal(param.value, self.layer_names)
            given = {param.name: param.value for param in params}
            with self._lock:
                free, occupied = self._occupancy
            free = given.get('occupancy_free_thresh', free)
            occupied = given.get('occupancy_occupied_thresh', occupied)
            if free > occupied:
                raise ValueError(f'occupancy_free_thresh ({free}) must not exceed occupancy_occupied_thresh '
                                 f'({occupied})')
            setters = self._live_setters()
            for param in params:
                if param.name in setters:
                    setters[param.name](param.value)
        except (GoalError, ValueError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _live_setters(self) -> dict:
        """Parameter name -> how a new value takes effect on the configured node (the parameters not
        named here are read at configure)."""
        c = self.completer
        setters = {
            'goal': self._set_goal,
            'window_overlap': lambda v: setattr(c, 'overlap', v),
            'likelihood_smoothing': lambda v: setattr(c, 'smoothing', v),
            'goal_likelihood': lambda v: setattr(c, 'likelihood', v),
            'context_decoder': lambda v: setattr(c.model, 'use_context', bool(v)),
            'house_completion': lambda v: setattr(c, 'house_completion', bool(v)),
            'robot_pose_timeout_s': lambda v: setattr(self._robot, 'timeout_s', v),
            'goal_pose_min_change_m': lambda v: setattr(self._guidance, 'min_change_m', v),
            'occupancy_free_thresh': lambda v: self._set_occupancy(0, v),
            'occupancy_occupied_thresh': lambda v: self._set_occupancy(1, v),
        }
        for name in SETTING_FIELDS:  # the goal pose's score weights
            setters[name] = lambda v, name=name: self._guidance.set_weights({name: v})
        return setters

    def _set_occupancy(self, i: int, value: float):
        """Threshold i (0: free, 1: occupied) of the occupancy input's conversion."""
        with self._lock:
            pair = list(self._occupancy)
            pair[i] = value
            self._occupancy = tuple(pair)

    # --- inputs ------------------------------------------------------------------------------------
    def _warn(self, key, status, line):
        """A problem with the input: diagnostics WARN with `status` (published now), the stat
        bad_inputs counted, and `line` logged, throttled per key."""
        with self._lock:
            self._stats['bad_inputs'] += 1
            self._level, self._message = DiagnosticStatus.WARN, status
        count = self._throttle.ready(key)
        if count is not None:
            self.get_logger().warning(line + suppressed(count))
        self.publish_diagnostics()

    def _submit(self, job):
        with self._lock:
            self._rate.arrived()
            if self._pending is not None and self._pending.fresh and not job.updates(self._pending):
                self._stats['maps_dropped'] += 1
            self._pending = job
            self._lock.notify_all()

    def _count_incomplete(self, n):
        with self._lock:
            self._stats['layer_sets_incomplete'] += n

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
            self._guidance.forget()  # where the robot stood and looked counts for one goal only
            self.get_logger().info(f'goal: {format_goal(goals, self.layer_names) or "none"}')
        self.publish_diagnostics()

    async def _on_complete(self, request, response):
        if not self._active:
            problem = f'{self.output_topic("complete")} called while the node is inactive; returned an empty grid'
            self._warn('service_inactive', problem, problem)
            return response
        with self._lock:
            have_map = self._pending is not None or self._last_job is not None
            if have_map:
                waiter = Future()
                self._waiters.append(waiter)
                self._lock.notify_all()
        if not have_map:
            problem = (f'{self.output_topic("complete")} called before any valid map arrived on '
                       f'{", ".join(self._map_inputs.topics[:2])}'
                       f'{", ..." if len(self._map_inputs.topics) > 2 else ""}; returned an empty grid')
            self._warn('service', problem, problem)
            return response
        msg = await waiter  # the worker answers every waiter, also when it stops
        if msg is not None:
            response.map = msg
            with self._lock:
                rejected = self._rejected
            if rejected is not None:  # the latest map was dropped: this answer is an earlier map's
                stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
                problem = (f'{self.output_topic("complete")}: the latest map (stamp {rejected[0]}) was '
                           f'rejected ({rejected[1]}); answered with the last valid map (stamp {stamp})')
                self._warn('service_stale', problem, problem)
        return response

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
        t0 = time.monotonic()
        try:
            with self._lock:
                free, occupied = self._occupancy
            result = self._map_inputs.complete(self.completer, job, goals, free, occupied)
            msgs = result.messages(OccupancyGrid, self.layer_names)
            msgs[COMPLETED_OCCUPANCY] = fill_grid(OccupancyGrid(), result.info, labels_to_occupancy(
                result.labels, result.observed, result.floor_percent, free, occupied))
            if not self._active:  # deactivated meanwhile: an inactive node publishes nothing
                return None
            for topic, msg in msgs.items():
                self._outputs[topic].publish(msg)
        except (MapFormatError, GoalError) as e:
            with self._lock:
                self._rejected = (job.stamp, str(e))  # the service says so while no later map is good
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
            if job.fresh:  # a new map, not the last one completed again (a service call, a goal change)
                self._rejected = None
            self._stats['maps_completed'] += 1
            self._latency_ms = (time.monotonic() - job.received) * 1e3
            self._timings = result.timings
            self._level, self._message = DiagnosticStatus.OK, 'ok'
        try:  # after _last_job is set: a goal that changes meanwhile re-completes this map
            self._guidance.publish(result, msgs[COMPLETED_MAP].header)
        except Exception as e:  # the grids are out; report it and go on
            if not self._stop and self.context.ok():
                self._report_error(job, e)
        with self._lock:
            self._rate.completed(time.monotonic() - t0)
        self.publish_diagnostics()
        return msgs

    def _report_error(self, job, e):
        """Diagnostics ERROR; the traceback logged the first time this error occurs, repeats of
        it as one short line at most every ERROR_REPEAT_S."""
        what = f'{type(e).__name__}: {e}'
        with self._lock:
            self._stats['errors'] += 1
            self._level, self._message = DiagnosticStatus.ERROR, f'completion failed: {what}'
        key = error_key(e)
        if self._throttle.first(key):
            self._throttle.ready(key, ERROR_REPEAT_S)
            self.get_logger().error(f'completion failed (stamp {job.stamp}):\n'
                                    f'{traceback.format_exc()}')
        else:
            count = self._throttle.ready(key, ERROR_REPEAT_S)
            if count is not None:
                self.get_logger().error(f'completion failed again (stamp {job.stamp}): {what} '
                                        f'(traceback logged before){suppressed(count)}')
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
                      'goal_likelihood': self.completer.likelihood_in_use,
                      'input_rate_hz': _hz(self._rate.input_hz),
                      'max_rate_hz': _hz(self._rate.capacity_hz),
                      'goal': format_goal(self._goals, self.layer_names),
                      'goal_state': self._guidance.state,
                      'robot_pose_type': self._robot.type_name or 'none yet',
                      'robot_pose': self._robot.describe(),
                      'input_format': self.input_format,
                      'lifecycle': 'active' if self._active else 'inactive'}
        return values

    def publish_diagnostics(self):
        if not self.context.ok():
            return
        values = self.diagnostics_values()
        age = self._robot.age_s()
        if age is not None:
            values['robot_pose_age_s'] = f'{age:.1f}'
        with self._lock:
            level, message = self._level, self._message
            behind, line = self._rate.behind, self._rate.describe()
        self._diagnostics.publish(level, message, values, behind, line)

    def destroy_node(self):
        logging.getLogger(PACKAGE_LOGGER).removeHandler(self._log_handler)
        self._active = False
        self._stop_worker()
        result = super().destroy_node()
        # the lifecycle state machine holds the rcl node: without this the node (and its Fast DDS
        # segments in /dev/shm) outlive destroy_node when the process ends with os._exit
        self._state_machine.destroy_when_not_in_use()
        return result

    def _stop_worker(self):
        """End the worker thread (a completion that runs is given STOP_WAIT_S, its result discarded)."""
        if self._worker is None:
            return
        with self._lock:
            self._stop = True
            self._lock.notify_all()
        self._abandon.set()  # a worker that has not served yet ends without serving
        self._go.set()
        if self._owns_model and self.completer is not None:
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

    @property
    def completing(self) -> bool:
        """The worker thread is still running (after destroy_node: inside an abandoned completion)."""
        return self._worker is not None and self._worker.is_alive()


def _try_shutdown():
    """rclpy.try_shutdown, where a signal's handler may shut the context down between its check and
    its call (RCLError "rcl_shutdown already called"): that is the shutdown asked for."""
    try:
        rclpy.try_shutdown()
    except Exception:
        if rclpy.ok():
            raise


def _hard_exit(code: int):
    """Leave without interpreter shutdown: a worker thread may still be inside torch, and a normal
    exit would run C++ static destructors under its running ops (std::terminate, SIGABRT)."""
    _try_shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def main(args=None):
    # a crash in native code (rcl, Fast DDS, torch) prints every thread's Python stack to stderr
    faulthandler.enable()
    rclpy.init(args=args)
    node = executor = None
    try:
        try:
            node = CompleterNode()
        except Exception as e:  # configuration or model file errors: say why, no traceback
            if not rclpy.ok():  # SIGINT / SIGTERM while starting: rclpy shut the context down under it
                get_logger('completer').info('stopped while starting')
                _hard_exit(0)
            get_logger('completer').fatal(f'cannot start: {type(e).__name__}: {e}')
            if isinstance(e, StartupTimeout):
                _hard_exit(1)
            return 1
        executor = make_executor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # a signal between start-up and spin: the context went down under the executor's set-up
    finally:
        try:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
            if node is not None:
                node.destroy_node()
        except Exception:
            if rclpy.ok():
                raise
        _try_shutdown()
    if node is None or node.completing:
        _hard_exit(0)  # stopped while starting (the worker may be warming up), or mid-completion
    return 0


def script_main():
    """The installed `completer`: main(), then an exit without the interpreter's shutdown. The node,
    its executor and the rcl context are down by then; the shutdown's C++ static destructors (Fast DDS,
    torch) ended two of about 550 node stops in one loaded run of two suites at once with SIGSEGV (-11)
    after a clean stop (cause not found; faulthandler now prints the stack of such a crash)."""
    _hard_exit(main())


if __name__ == '__main__':
    script_main()
