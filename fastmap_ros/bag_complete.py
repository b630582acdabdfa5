"""`python -m fastmap_ros bag IN OUT`: complete every map of a recorded bag offline.

OUT holds every message of IN unchanged (raw bytes; same topics, types, definitions, log times and
QoS profiles) plus, for each input map, what the completer node publishes for it: the completed
label grid on <prefix>/completed_map, the goal likelihood (0..100) on <prefix>/goal_likelihood and,
with --publish-layers, <prefix>/completed_map/<layer>; each with the input map's header, written at
the input's log time, on connections offered TRANSIENT_LOCAL + RELIABLE (a player re-latches them).

The goal of a map is the last valid std_msgs/String on the goal topic logged at or before it
(--goal before the first one); an invalid goal string is reported and the previous goal kept.
Maps are completed with the node's own code (fastmap_ros.pipeline), --batch N of them through one
model call, so the outputs equal the node's for the same map, goal, model and settings.

IN: a rosbag2 directory or a single .mcap / .db3 file. OUT: ending in .mcap or .db3, that single
file; otherwise a rosbag2 directory (storage: --storage, else that of IN). OUT is written beside
itself under a hidden temporary name and renamed at the end; an existing OUT is only replaced
with --force.
"""
import argparse
import bisect
import copy
import sys
import threading
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msg_adapters import MapFormatError

from .backends import BACKENDS
from .bag_io import (BagError, describe_error, deserialize, empty_grid, FILE_SUFFIXES,
                     GRID_TYPE, InputBag, OutputBag, serialize, STORAGES, STRING_TYPE)
from .checkpoint import ModelFileError
from .goals import GoalError, parse_goal
from .inference import FastMap
from .pipeline import (COMPLETED_MAP, DEFAULT_MAX_CELLS, GOAL_LIKELIHOOD, layer_topics, LayerSets,
                       MapCompleter)

PROG = 'python -m fastmap_ros bag'
INPUT_FORMATS = ('labels', 'layers')
MAX_WINDOWS = 32  # windows in one model call (tiling.complete_map's max_batch)
MAX_PARTIAL_SETS = 64  # layer sets waiting for their remaining layers
DEFAULT_BATCH = 1  # batching gave no measurable gain on a 2-core CPU: see benchmarks/bench_bag.py
# backends whose result for a window does not depend on the other windows of its batch;
# onnx-int8 quantizes activations with one scale per batch, so its maps run one at a time
BATCH_INVARIANT_BACKENDS = ('torch', 'onnx')


# --- batching ----------------------------------------------------------------------------------
class _WindowRequest:
    """One complete_windows() call of a map being completed, waiting for its batch."""

    def __init__(self, layers, observed, goals, conditional):
        self.layers = np.asarray(layers, np.float32)
        self.observed = np.asarray(observed, bool)
        self.goals = np.asarray(goals, np.int64).reshape(-1)
        self.conditional = bool(conditional)
        self.result = self.error = None
        self.done = False


class _GatheringModel:
    """Stands in for the FastMap inside a MapCompleter: complete_windows() hands its windows to
    the BatchCompleter and waits for the batched result; all else is the real model's."""

    def __init__(self, model, batcher):
        self._model = model
        self._batcher = batcher

    def __getattr__(self, name):
        return getattr(self._model, name)

    def complete_windows(self, layers, observed, goals, conditional=True):
        return self._batcher._request(_WindowRequest(layers, observed, goals, conditional))


def _outcome(job, completer):
    try:
        return job(completer)
    except Exception as e:  # the caller decides which failures are the map's fault
        return e


def _chunks(requests, max_windows):
    """Whole requests packed into model calls of at most max_windows windows (or one request)."""
    chunk, size = [], 0
    for req in requests:
        if chunk and size + len(req.goals) > max_windows:
            yield chunk
            chunk, size = [], 0
        chunk.append(req)
        size += len(req.goals)
    if chunk:
        yield chunk


class BatchCompleter:
    """Completes several maps at once with one MapCompleter.

    Each map runs MapCompleter's own code (what the node runs) in a worker thread; once every map
    in flight waits for the model, their model calls run as one batch in the calling thread (the
    model never competes with the workers for the GIL). The model treats every window of a batch
    independently, so each result equals that of a single-map call; for a backend that does not
    (see BATCH_INVARIANT_BACKENDS) maps run one at a time, unbatched.
    """

    def __init__(self, completer: MapCompleter, batch: int = DEFAULT_BATCH,
                 max_windows: int = MAX_WINDOWS):
        self.completer = completer
        self.invariant = getattr(completer.model, 'backend', 'torch') in BATCH_INVARIANT_BACKENDS
        self.batch = max(1, int(batch)) if self.invariant else 1
        self.max_windows = max(1, int(max_windows))
        self._cond = threading.Condition()
        self._running = 0  # jobs computing (neither waiting for the model nor finished)
        self._requests = []
        self._cancelled = False
        self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:  # e.g. Ctrl-C while jobs wait for the model: let them end
            self._cancel()
        self.close()
        return False

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def _cancel(self):
        with self._cond:
            self._cancelled = True
            for req in self._requests:
                req.error, req.done = RuntimeError('batch cancelled'), True
            self._requests = []
            self._cond.notify_all()

    def complete_many(self, jobs) -> list:
        """jobs: callables job(completer) -> CompletionResult, such as
        ``lambda c: c.complete_label_msg(msg, goals)``. -> one outcome per job, in order: its
        result, or the exception it raised. Runs `batch` jobs at a time."""
        jobs = list(jobs)
        outcomes = []
        for start in range(0, len(jobs), self.batch):
            outcomes += self._run_batch(jobs[start:start + self.batch])
        return outcomes

    def _run_batch(self, jobs):
        if len(jobs) == 1:
            return [_outcome(jobs[0], self.completer)]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.batch, thread_name_prefix='fastmap_batch')
        gathering = copy.copy(self.completer)  # the completer's settings now, the model's stand-in
        gathering.model = _GatheringModel(self.completer.model, self)
        with self._cond:
            self._running = len(jobs)
        futures = [self._pool.submit(self._run_job, job, gathering) for job in jobs]
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._running == 0)
                requests, self._requests = self._requests, []
            if not requests:  # nobody computing, nobody waiting: all done
                return [future.result() for future in futures]
            self._serve(requests)

    def _run_job(self, job, completer):
        try:
            return _outcome(job, completer)
        finally:
            with self._cond:
                self._running -= 1
                self._cond.notify_all()

    def _request(self, req):  # in a worker thread
        with self._cond:
            if self._cancelled:
                raise RuntimeError('batch cancelled')
            self._requests.append(req)
            self._running -= 1
            self._cond.notify_all()
            self._cond.wait_for(lambda: req.done)
        if req.error is not None:
            raise req.error
        return req.result

    def _serve(self, requests):  # in the calling thread, while every job waits or is done
        model = self.completer.model
        for conditional in sorted({req.conditional for req in requests}):
            group = [req for req in requests if req.conditional == conditional]
            for chunk in _chunks(group, self.max_windows):
                try:
                    probs, likelihood = model.complete_windows(
                        np.concatenate([req.layers for req in chunk]),
                        np.concatenate([req.observed for req in chunk]),
                        np.concatenate([req.goals for req in chunk]), conditional=conditional)
                except Exception as e:
                    for req in chunk:
                        req.error = e
                    continue
                start = 0
                for req in chunk:
                    end = start + len(req.goals)
                    req.result = (probs[start:end], likelihood[start:end])
                    start = end
        with self._cond:
            for req in requests:
                req.done = True
            self._running += len(requests)
            self._cond.notify_all()


# --- inputs ------------------------------------------------------------------------------------
class GoalTimeline:
    """The goal in force at any log time: the last valid goal logged at or before it."""

    def __init__(self, initial=()):
        self.initial = tuple(initial)
        self.times, self.goals = [], []

    def add(self, log_time: int, goals):
        index = bisect.bisect_right(self.times, log_time)
        self.times.insert(index, log_time)
        self.goals.insert(index, tuple(goals))

    def at(self, log_time: int) -> tuple:
        index = bisect.bisect_right(self.times, log_time)
        return self.goals[index - 1] if index else self.initial


@dataclass
class MapJob:
    log_time: int
    topic: str  # for reports
    run: object  # run(completer) -> CompletionResult


class Report:
    """Counts of what could not be used, by topic, with the first reason seen."""

    def __init__(self):
        self.counts, self.reasons = Counter(), {}

    def add(self, kind: str, topic: str, reason: str):
        self.counts[kind, topic] += 1
        self.reasons.setdefault((kind, topic), reason)

    def lines(self) -> list:
        what = {'undecodable': 'message(s) could not be decoded; copied unchanged, not used',
                'rejected': 'map(s) rejected; copied unchanged, not completed',
                'goal': 'goal(s) rejected; copied unchanged, the previous goal kept'}
        return [f'{n} {what[kind]} on {topic}: {self.reasons[kind, topic]}'
                for (kind, topic), n in sorted(self.counts.items())]


def _decode(conn, raw, msgtype, report):
    if conn.msgtype != msgtype:
        report.add('undecodable', conn.topic, f'type {conn.msgtype}, expected {msgtype}')
        return None
    try:
        return deserialize(raw, msgtype)
    except Exception as e:  # malformed CDR
        report.add('undecodable', conn.topic, describe_error(e))
        return None


def read_goals(bag, goal_topic, layer_names, initial, report) -> GoalTimeline:
    timeline = GoalTimeline(initial)
    conns = [c for c in bag.connections if c.topic == goal_topic]
    if not conns:
        return timeline
    for conn, log_time, raw in bag.messages(conns):
        msg = _decode(conn, raw, STRING_TYPE, report)
        if msg is None:
            continue
        try:
            timeline.add(log_time, parse_goal(msg.data, layer_names))
        except GoalError as e:
            report.add('goal', conn.topic, f'{msg.data[:40]!r}: {e}')
    return timeline


# --- the tool ----------------------------------------------------------------------------------
def output_names(layer_names, publish_layers: bool) -> list:
    """Output topics relative to the prefix, as CompletionResult.grids() keys them."""
    names = [COMPLETED_MAP, GOAL_LIKELIHOOD]
    if publish_layers:
        names += layer_topics(COMPLETED_MAP, layer_names)
    return names


def _input_topics(args, layer_names) -> dict:
    """Input topic -> layer index (None for a label grid)."""
    if args.input_format == 'labels':
        return {args.topic: None}
    return {topic: i for i, topic in enumerate(layer_topics(args.topic, layer_names))}


def _check_inputs(args, conns, topics):
    present = {c.topic for c in conns}
    grid_topics = sorted({c.topic for c in conns if c.msgtype == GRID_TYPE})
    found = ', '.join(grid_topics) or 'none'
    if not present & set(topics):
        raise BagError(f'no {args.input_format} input on {args.topic}'
                       f'{"/<layer>" if args.input_format == "layers" else ""} in {args.input}; '
                       f'OccupancyGrid topics there: {found}')
    missing = [t for t in topics if t not in present]
    if missing:
        raise BagError(f'{len(missing)} of {len(topics)} layer topics are missing in '
                       f'{args.input} (first: {missing[0]}); OccupancyGrid topics there: {found}')


def complete_bag(args, model=None, log=None) -> dict:
    """Run the tool with parsed arguments; `model`: an already loaded FastMap to use.
    -> summary counts. Raises BagError, GoalError, ModelFileError or ValueError (bad settings)."""
    log = log or (lambda text: tqdm.write(f'{PROG}: {text}', file=sys.stderr))
    t0 = time.perf_counter()
    in_path, out_path = Path(args.input), Path(args.output)
    if in_path.exists() and out_path.exists() and in_path.resolve() == out_path.resolve():
        raise BagError('OUT must not be IN')
    if out_path.resolve().is_relative_to(in_path.resolve()) and in_path.is_dir():
        raise BagError('OUT must not lie inside IN')
    if model is None:
        model = FastMap(args.model or None, threads=args.threads, backend=args.backend,
                        use_context=not args.patch_decoder)
    completer = MapCompleter(model, overlap=args.overlap, smoothing=args.smoothing,
                             publish_layers=args.publish_layers, max_cells=args.max_cells)
    layer_names = completer.layer_names
    initial = parse_goal(args.goal, layer_names)
    prefix = '/' + args.output_prefix.strip('/') if args.output_prefix.strip('/') else ''
    names = output_names(layer_names, completer.publish_layers)
    report = Report()
    summary = Counter()
    with InputBag(in_path) as bag:
        conns = bag.connections
        topics = _input_topics(args, layer_names)
        _check_inputs(args, conns, topics)
        clash = sorted({f'{prefix}/{n}' for n in names} & {c.topic for c in conns})
        if clash:
            raise BagError(f'{args.input} already has {clash[0]}; choose another --output-prefix')
        storage = args.storage or FILE_SUFFIXES.get(out_path.suffix) or bag.storage or 'mcap'
        goals = read_goals(bag, args.goal_topic, layer_names, initial, report)
        if args.batch > 1 and getattr(model, 'backend', 'torch') not in BATCH_INVARIANT_BACKENDS:
            log(f'note: backend {model.backend} depends on the batch; maps run one at a time '
                'so that results equal the node\'s')
        counts = [sum(c.msgcount for c in conns if c.topic == t) for t in topics]
        sets = LayerSets(len(layer_names), MAX_PARTIAL_SETS)
        with OutputBag(out_path, storage, args.force) as out, \
                BatchCompleter(completer, args.batch) as batcher, \
                tqdm(total=min(counts), unit='map', desc='completing', file=sys.stderr,
                     disable=True if args.no_progress else None, dynamic_ncols=True) as bar:
            out.set_custom_data(bag.custom_data)
            copies = {c.id: out.copy_connection(c) for c in conns}
            outputs = {name: out.add_topic(f'{prefix}/{name}') for name in names}
            pending = []

            def flush():
                outcomes = batcher.complete_many([job.run for job in pending])
                for job, result in zip(pending, outcomes):
                    if isinstance(result, (MapFormatError, GoalError)):
                        report.add('rejected', job.topic, str(result))
                    elif isinstance(result, Exception):
                        raise BagError(f'completing the map logged at {job.log_time} ns on '
                                       f'{job.topic} failed: {describe_error(result)}')
                    else:
                        for name, msg in result.messages(empty_grid, layer_names).items():
                            out.write(outputs[name], job.log_time, serialize(msg))
                        summary['maps'] += 1
                bar.update(len(pending))
                pending.clear()

            for conn, log_time, raw in bag.messages():
                out.write(copies[conn.id], log_time, raw)
                summary['copied'] += 1
                if conn.topic not in topics:
                    continue
                msg = _decode(conn, raw, GRID_TYPE, report)
                if msg is None:
                    continue
                goal = goals.at(log_time)
                if args.input_format == 'labels':
                    job = MapJob(log_time, conn.topic,
                                 lambda c, msg=msg, goal=goal: c.complete_label_msg(msg, goal))
                else:
                    msgs = sets.add(topics[conn.topic], msg)
                    if msgs is None:
                        continue
                    job = MapJob(log_time, f'{args.topic}/<layer>',
                                 lambda c, msgs=msgs, goal=goal: c.complete_layer_msgs(msgs, goal))
                pending.append(job)
                if len(pending) >= batcher.batch:
                    flush()
            flush()
            sets.finish()
    for line in report.lines():
        log(f'warning: {line}')
    if sets.incomplete:
        log(f'warning: {sets.incomplete} layer set(s) on {args.topic}/<layer> never got all '
            f'{len(layer_names)} layers; not completed')
    elapsed = time.perf_counter() - t0
    summary.update({'written': out.count, 'seconds': elapsed, 'incomplete_sets': sets.incomplete,
                    **{f'{kind}:{topic}': n for (kind, topic), n in report.counts.items()}})
    return dict(summary)


def replay_through_node(model, rows, prefix: str = '/bag_replay', threads: int = 1,
                        timeout: float = 60.0, warmup: int = 0):
    """The live-node reference (tests, benchmarks/bench_bag.py; needs rclpy): bag rows
    [(topic, msgtype, log time, raw)] replayed into an in-process completer node running `model`,
    one map at a time (fastmap_ros.demo.BagPlayer), with /fastmap/... moved to <prefix>/...
    The first `warmup` rows are played once before. -> (BagPlayer.play() of the rows, seconds)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from .completer_node import CompleterNode, make_executor
    from .demo import BagPlayer

    rows = [(topic.replace('/fastmap/', prefix + '/', 1), *rest) for topic, *rest in rows]
    context = Context()
    rclpy.init(context=context)
    try:
        node = CompleterNode('bag_replay_completer', model=model, context=context,
                             parameter_overrides=[
                                 Parameter('threads', value=threads),
                                 Parameter('input_topic', value=f'{prefix}/semantic_map'),
                                 Parameter('goal_topic', value=f'{prefix}/goal'),
                                 Parameter('output_prefix', value=prefix)])
        client = Node('bag_replay_client', context=context)
        executor = make_executor(context)
        executor.add_node(node)
        executor.add_node(client)
        threading.Thread(target=executor.spin, daemon=True).start()
        try:
            player = BagPlayer(client, node, timeout)
            if warmup:
                player.play(rows[:warmup], goal_topic=f'{prefix}/goal')
            t0 = time.perf_counter()
            played = player.play(rows, goal_topic=f'{prefix}/goal')
            return played, time.perf_counter() - t0
        finally:
            executor.shutdown(timeout_sec=2.0)
            node.destroy_node()
            client.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('input', metavar='IN', help='input bag: rosbag2 directory, .mcap or .db3 file')
    ap.add_argument('output', metavar='OUT', help='output bag (.mcap / .db3 file, or a directory)')
    ap.add_argument('--goal', default='', help='goal before the bag\'s first goal message, e.g. '
                    '"chair" or "bed, toilet" (default: none)')
    ap.add_argument('--storage', choices=tuple(STORAGES), default=None,
                    help='output storage (default: from OUT\'s suffix, else that of IN)')
    ap.add_argument('--input-format', choices=INPUT_FORMATS, default='labels',
                    help='labels: one label grid on --topic; layers: one percent grid per layer '
                    'on --topic/<layer> (default: labels)')
    ap.add_argument('--topic', default='/fastmap/semantic_map',
                    help='input map topic, or the layer topics\' prefix (default: %(default)s)')
    ap.add_argument('--goal-topic', default='/fastmap/goal', help='default: %(default)s')
    ap.add_argument('--output-prefix', default='/fastmap', help='default: %(default)s')
    ap.add_argument('--publish-layers', action='store_true',
                    help='also write <prefix>/completed_map/<layer> percent grids')
    ap.add_argument('--batch', type=int, default=DEFAULT_BATCH,
                    help='maps run through the model together; results are the same for any '
                    'value (default: %(default)s)')
    ap.add_argument('--force', action='store_true', help='replace an existing OUT')
    ap.add_argument('--model', default=None, help='model .safetensors (default: the shipped one)')
    ap.add_argument('--threads', type=int, default=None, help='torch threads (default: torch\'s)')
    ap.add_argument('--backend', choices=BACKENDS, default=None,
                    help='token step backend, as FastMap (default: $FASTMAP_BACKEND or torch)')
    ap.add_argument('--patch-decoder', action='store_true',
                    help="the tokenizer's patch decoder only, as the node's default context_decoder:=false "
                         "(default: the model's context decoder where it has one)")
    ap.add_argument('--overlap', type=float, default=0.25,
                    help='window overlap, as the node\'s window_overlap (default: %(default)s)')
    ap.add_argument('--smoothing', type=float, default=0.0,
                    help='likelihood smoothing sigma in cells, as the node\'s '
                    'likelihood_smoothing (default: %(default)s)')
    ap.add_argument('--max-cells', type=int, default=DEFAULT_MAX_CELLS,
                    help='largest map accepted, width * height (default: %(default)s)')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    return ap


def main(argv=None) -> int:
    """`python -m fastmap_ros bag ...` passes argv; the `bag_complete` script reads sys.argv."""
    ap = build_parser(PROG if argv is not None else Path(sys.argv[0]).name)
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.batch < 1:
        ap.error('--batch must be >= 1')
    if args.threads is not None and args.threads < 1:
        ap.error('--threads must be >= 1')
    try:
        summary = complete_bag(args)
    except (GoalError, ValueError) as e:  # bad --goal or settings (BagError is no ValueError)
        print(f'{ap.prog}: error: {e}', file=sys.stderr)
        return 2
    except (BagError, ModelFileError) as e:
        print(f'{ap.prog}: error: {e}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f'{ap.prog}: interrupted; {args.output} was not written', file=sys.stderr)
        return 130
    rate = summary.get('maps', 0) / max(summary['seconds'], 1e-9)
    print(f'{args.output}: {summary.get("copied", 0)} messages copied, {summary.get("maps", 0)} '
          f'maps completed ({summary["written"] - summary.get("copied", 0)} output messages), '
          f'{summary["seconds"]:.1f} s, {rate:.2f} maps/s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
