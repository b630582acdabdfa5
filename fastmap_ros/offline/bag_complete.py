"""`python -m fastmap_ros bag IN OUT`: complete every map of a recorded bag offline.

OUT holds every message of IN unchanged (raw bytes; same topics, types, definitions, log times and
QoS profiles) plus, for each input map, what the completer node publishes for it: the completed
label grid on <prefix>/completed_map, the goal likelihood (0..100) on <prefix>/goal_likelihood and,
with --publish-layers, <prefix>/completed_map/<layer>; each with the input map's header, written at
the input's log time, on connections offered TRANSIENT_LOCAL + RELIABLE (a player re-latches them).

The goal of a map is the last valid std_msgs/String on the goal topic logged at or before it
(--goal before the first one); an invalid goal string is reported and the previous goal kept.
Maps are completed with the node's own code (fastmap_ros.completion.completer), --batch N of them through one
model call, so the outputs equal the node's for the same map, goal, model and settings.

IN: a rosbag2 directory or a single .mcap / .db3 file. OUT: ending in .mcap or .db3, that single
file; otherwise a rosbag2 directory (storage: --storage, else that of IN). OUT is written beside
itself under a hidden temporary name and renamed at the end; an existing OUT is only replaced
with --force.
"""
import argparse
import os
import signal
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from msg_adapters import MapFormatError

from fastmap_ros import settings
from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.completion.goals import GoalError, parse_goal
from fastmap_ros.completion.layer_sets import LayerSets
from fastmap_ros.completion.topics import COMPLETED_MAP, GOAL_LIKELIHOOD, layer_topics
from fastmap_ros.model.checkpoint import ModelFileError
from fastmap_ros.offline.bag_io import (BagError, describe_error, deserialize, empty_grid, FILE_SUFFIXES,
                                        GRID_TYPE, InputBag, OutputBag, serialize, STORAGES, STRING_TYPE)
from fastmap_ros.offline.batching import BATCH_INVARIANT_BACKENDS, BatchCompleter, DEFAULT_BATCH
from fastmap_ros.offline.goal_timeline import GoalTimeline
from fastmap_ros.runtime.inference import FastMap

PROG = 'python -m fastmap_ros bag'
# the node's settings that the tool takes as options (same names, dashes for underscores)
SETTINGS = ('input_format', 'input_topic', 'goal_topic', 'output_prefix', 'publish_layers', 'model_path',
            'threads', 'backend', 'window_overlap', 'likelihood_smoothing', 'goal_likelihood', 'reuse_windows',
            'house_completion', 'max_cells', 'max_partial_sets')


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
        return {args.input_topic: None}
    return {topic: i for i, topic in enumerate(layer_topics(args.input_topic, layer_names))}


def _check_inputs(args, conns, topics):
    present = {c.topic for c in conns}
    grid_topics = sorted({c.topic for c in conns if c.msgtype == GRID_TYPE})
    found = ', '.join(grid_topics) or 'none'
    if not present & set(topics):
        raise BagError(f'no {args.input_format} input on {args.input_topic}'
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
    # the node's relative default names, as they resolve in the root namespace (bag topics are absolute)
    args = argparse.Namespace(**{**vars(args), 'input_topic': settings.absolute(args.input_topic),
                                 'goal_topic': settings.absolute(args.goal_topic)})
    in_path, out_path = Path(args.input), Path(args.output)
    if in_path.exists() and out_path.exists() and in_path.resolve() == out_path.resolve():
        raise BagError('OUT must not be IN')
    if out_path.resolve().is_relative_to(in_path.resolve()) and in_path.is_dir():
        raise BagError('OUT must not lie inside IN')
    if model is None:
        model = FastMap(args.model_path or None, threads=args.threads, backend=args.backend,
                        use_context=not args.patch_decoder)
    completer = MapCompleter(model, overlap=args.window_overlap, smoothing=args.likelihood_smoothing,
                             publish_layers=args.publish_layers, max_cells=args.max_cells,
                             reuse_windows=args.reuse_windows, likelihood=args.goal_likelihood,
                             house_completion=args.house_completion)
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
        sets = LayerSets(len(layer_names), args.max_partial_sets)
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
                    job = MapJob(log_time, f'{args.input_topic}/<layer>',
                                 lambda c, msgs=msgs, goal=goal: c.complete_layer_msgs(msgs, goal))
                pending.append(job)
                if len(pending) >= batcher.batch:
                    flush()
            flush()
            sets.finish()
    for line in report.lines():
        log(f'warning: {line}')
    if sets.incomplete:
        log(f'warning: {sets.incomplete} layer set(s) on {args.input_topic}/<layer> never got all '
            f'{len(layer_names)} layers; not completed')
    elapsed = time.perf_counter() - t0
    summary.update({'written': out.count, 'seconds': elapsed, 'incomplete_sets': sets.incomplete,
                    **{f'{kind}:{topic}': n for (kind, topic), n in report.counts.items()}})
    return dict(summary)


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('input', metavar='IN', help='input bag: rosbag2 directory, .mcap or .db3 file')
    ap.add_argument('output', metavar='OUT', help='output bag (.mcap / .db3 file, or a directory)')
    ap.add_argument('--goal', default='', help='goal before the bag\'s first goal message, e.g. '
                    '"chair" or "bed, toilet" (default: none)')
    ap.add_argument('--storage', choices=tuple(STORAGES), default=None,
                    help='output storage (default: from OUT\'s suffix, else that of IN)')
    ap.add_argument('--batch', type=int, default=DEFAULT_BATCH,
                    help='maps run through the model together; results are the same for any '
                    'value (default: %(default)s)')
    ap.add_argument('--force', action='store_true', help='replace an existing OUT')
    ap.add_argument('--patch-decoder', action='store_true',
                    help="the tokenizer's patch decoder only, as the paper and the node's "
                         "context_decoder:=false (default: the model's context decoder where it has one)")
    settings.add_options(ap, SETTINGS, input_topic={'help': 'input map topic, or the layer topics\' prefix '
                                                            '(default: %(default)s)'},
                         model_path={'help': 'model .safetensors (default: the shipped one)'})
    ap.add_argument('--topic', dest='input_topic', default=argparse.SUPPRESS, help='the same as --input-topic')
    ap.add_argument('--model', dest='model_path', default=argparse.SUPPRESS, help='the same as --model-path')
    ap.add_argument('--no-progress', action='store_true', help='no progress bar')
    return ap


def main(argv=None) -> int:
    """`python -m fastmap_ros bag ...` passes argv; the `bag_complete` script reads sys.argv."""
    ap = build_parser(PROG if argv is not None else Path(sys.argv[0]).name)
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.batch < 1:
        ap.error('--batch must be >= 1')
    settings.check_args(ap, args, SETTINGS)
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


def script_main() -> int:
    """The installed `bag_complete`: main(), and after an interruption (130) an exit without the
    interpreter's shutdown. The staging folder is gone and the batch threads have ended by then,
    but a normal exit ended about one interrupted run in five killed by SIGINT (-2) instead of 130
    (cause not found)."""
    try:
        code = main()
    except KeyboardInterrupt:
        code = 130
    if code == 130:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the staging folder is gone: nothing to stop now
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == '__main__':
    sys.exit(script_main())
