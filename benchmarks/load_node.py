#!/usr/bin/env python3
"""Load and latency of the live completer node (issues 3 and 5), over loopback DDS.

    python benchmarks/load_node.py [--rate 30] [--duration 300] [--size 224 [448 896 ...]]
                                   [--threads 2] [--goal chair] [--stages] [--shm-profile]
                                   [--model PATH] [--backend B] [--domain-id N]
                                   [--configs MODEL:BACKEND ...]

Starts `python -m fastmap_ros.ros.completer_node --ros-args -p threads:=N` as a child process, in a ROS
domain of its own restricted to this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST). For each
--size it publishes synthetic label maps of size x size cells at 5 cm (fastmap_ros.worlds.synthetic_maps,
a different map each time) on /fastmap/semantic_map at --rate Hz for --duration s, receives
/fastmap/completed_map and /diagnostics, and prints markdown tables:
- per size: maps published / completed / dropped (the node's maps_dropped, and by stamp: published
  maps whose completed map never came), lost (neither completed nor counted by the node), latency
  from publish to receipt of the completed map of the same stamp (p50 / p95 / p99 / max), the
  node's own per-map split (median adapters_ms / model_ms / post_ms from its diagnostics), and
  whether the newest map was completed (after the last publish, the last completed stamp is the
  last published one);
- node memory: VmRSS once up (idle), at the end, and VmHWM (peak), from /proc/<pid>/status;
- stop: seconds from SIGINT to exit while maps still arrive, traceback printed or not, Fast DDS
  shared memory segments left in /dev/shm;
- with --stages: FastMap's parts timed in this process on the same maps' windows (same thread
  count, node idle): tokenizer encode (FastMap.tokens_in), transformer (FastMap.token_probs), and
  the decode (the rest of FastMap.complete_windows: patch table lookup, likelihood, paste-back).

With --configs, one node per MODEL:BACKEND (default = the shipped model, default-context = the same
with context_decoder:=true, vitb = ViT-B with random weights as in `python -m fastmap_ros bench`,
or a path) runs after the other in this one run, and a
last table gives each one's end-to-end latency as a speed-up against the vitb config.

Issue 5 (end to end vs ViT-B): --configs default:torch default:auto vitb:torch --rate 2 --duration 20
Issue 3 (size sweep): --size 224 448 896 --rate 10 --duration 30 --stages
Issue 5 (10 maps/s of 224 x 224 without drops): --rate 10 --duration 30 --size 224
Load (memory over time): the defaults (--rate 30 --duration 300).
The first map of each size is a warm-up and not counted. It stops by itself: besides --duration
per size, every wait has a limit (START_S, WARMUP_S, DRAIN_S, STOP_S; then the node is killed).
Not a test: nothing is asserted; the figures depend on the machine and on what else runs there.
"""
import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from fastmap_ros.tools.bench import _cpu_name, _fmt  # noqa: E402
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels  # noqa: E402
from msg_adapters import fill_grid, GridInfo  # noqa: E402

SHM_PROFILE = ROOT / 'params' / 'fastdds_shm.xml'
START_S = 90.0  # node start-up (imports, model load)
WARMUP_S = 60.0  # the first completion of a size
DRAIN_S = 20.0  # after the last publish, for the newest map to come back
STOP_S = 30.0  # SIGINT to exit before the node is killed
POOL_SEEDS = 3  # houses per size; each explored in POOL_STEPS growing maps
POOL_STEPS = 5
STAGES = ('adapters_ms', 'model_ms', 'post_ms')
STOP_STAMP = 1_000_000_000  # stamps (sec) of the maps sent while stopping; size k uses (k+1) M


def percentile(values, q):
    """Nearest-rank percentile (q in 0..100) of a non-empty list."""
    s = sorted(values)
    return s[min(len(s) - 1, max(0, int(np.ceil(q / 100 * len(s))) - 1))]


def shm_segments() -> set:
    try:
        return {name for name in os.listdir('/dev/shm') if 'fastrtps' in name}
    except OSError:
        return set()


class Memory(threading.Thread):
    """Samples VmRSS / VmHWM (MiB) of one process every `period` s until it exits."""

    def __init__(self, pid, period=0.25):
        super().__init__(daemon=True)
        self.path, self.period = f'/proc/{pid}/status', period
        self.rss, self.hwm = [], 0.0
        self.stop = threading.Event()

    def read(self):
        try:
            with open(self.path) as f:
                fields = dict(line.split(':', 1) for line in f if ':' in line)
        except OSError:
            return None
        kib = lambda key: float(fields[key].split()[0]) if key in fields else float('nan')  # noqa: E731
        rss, self.hwm = kib('VmRSS') / 1024, max(self.hwm, kib('VmHWM') / 1024)
        self.rss.append(rss)
        return rss

    def run(self):
        while not self.stop.wait(self.period) and self.read() is not None:
            pass


def map_pool(size):
    """OccupancyGrid messages of POOL_SEEDS houses explored step by step (a varied stream)."""
    from nav_msgs.msg import OccupancyGrid
    msgs = []
    for seed in range(POOL_SEEDS):
        _, labels, masks = explore_sequence(100 + seed, size, size, steps=POOL_STEPS)
        msgs += [fill_grid(OccupancyGrid(), GridInfo(size, size, 0.05, frame_id='map'),
                           partial_labels(labels, m)) for m in masks]
    return msgs


class Client:
    """This process' side: a publisher of maps, completed maps and diagnostics received."""

    def __init__(self, domain_id):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.msg import OccupancyGrid
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        self.rclpy, self.context = rclpy, Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('fastmap_load', context=self.context)
        reliable = dict(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        self.pub = self.node.create_publisher(OccupancyGrid, '/fastmap/semantic_map',
                                              QoSProfile(depth=5, **reliable))
        self.cond = threading.Condition()
        self.received = {}  # stamp -> monotonic time of receipt
        self.last_stamp = None
        self.diag = []  # (monotonic time, {key: value}) of the completer's statuses
        self.layers = []
        self.node.create_subscription(OccupancyGrid, '/fastmap/completed_map', self._on_map,
                                      QoSProfile(depth=50, **reliable))
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      QoSProfile(depth=100, **reliable))
        self.node.create_subscription(String, '/fastmap/layers', self._on_layers, QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, **reliable))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_map(self, msg):
        now = time.monotonic()
        stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        with self.cond:
            self.received.setdefault(stamp, now)
            self.last_stamp = stamp
            self.cond.notify_all()

    def _on_diag(self, msg):
        now = time.monotonic()
        for s in msg.status:
            if s.name == 'fastmap_ros: completer':
                with self.cond:
                    self.diag.append((now, {kv.key: kv.value for kv in s.values}))
                    self.cond.notify_all()

    def _on_layers(self, msg):
        with self.cond:
            self.layers.append(msg)
            self.cond.notify_all()

    def wait(self, pred, timeout) -> bool:
        with self.cond:
            return self.cond.wait_for(pred, timeout)

    def publish(self, msg, stamp):
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
        msg.info.map_load_time = msg.header.stamp
        sent = time.monotonic()
        self.pub.publish(msg)
        return sent

    def latest_diag(self) -> dict:
        with self.cond:
            return dict(self.diag[-1][1]) if self.diag else {}

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


def start_node(args, env, log_path, model='', backend='torch', params=()):
    cmd = [sys.executable, '-m', 'fastmap_ros.ros.completer_node', '--ros-args',
           '-p', f'threads:={args.threads}', '-p', f'backend:={backend}']
    for param in params:
        cmd += ['-p', param]
    if args.goal:
        cmd += ['-p', f'goal:={args.goal}']
    if model:
        cmd += ['-p', f'model_path:={model}']
    log = open(log_path, 'w')
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT), log


def run_size(client, size, args, first_sec):
    """Publish maps of one size at args.rate for args.duration s; -> one result dict."""
    pool = map_pool(size)
    warm = (first_sec, 0)
    client.publish(pool[0], warm)
    if not client.wait(lambda: warm in client.received, WARMUP_S):
        return {'size': size, 'error': f'no completed map within {WARMUP_S:.0f} s (warm-up)'}
    time.sleep(1.2)  # the node's status after the warm-up (it also publishes one every second)
    base = client.latest_diag()
    base_counted = int(base.get('maps_completed', 0)) + int(base.get('maps_dropped', 0))
    with client.cond:
        diag_start = len(client.diag)
    count = max(1, int(round(args.rate * args.duration)))
    sent, t0 = {}, time.monotonic()
    for k in range(count):
        delay = t0 + k / args.rate - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        stamp = (first_sec + 1 + k, 0)
        sent[stamp] = client.publish(pool[(k + 1) % len(pool)], stamp)
    publish_s = time.monotonic() - t0
    last = stamp
    newest = client.wait(lambda: last in client.received, DRAIN_S)

    def all_counted():  # every map published is completed or counted as dropped by the node
        v = client.diag[-1][1] if client.diag else {}
        return (int(v.get('maps_completed', 0)) + int(v.get('maps_dropped', 0))
                - base_counted >= count)
    client.wait(all_counted, 3.0)
    end = client.latest_diag()
    with client.cond:
        received = {s: client.received[s] for s in sent if s in client.received}
        last_completed = client.last_stamp
        diags = [v for _, v in client.diag[diag_start:]]
    latencies = [1e3 * (received[s] - sent[s]) for s in received]
    completed_node = int(end.get('maps_completed', 0)) - int(base.get('maps_completed', 0))
    dropped_node = int(end.get('maps_dropped', 0)) - int(base.get('maps_dropped', 0))
    # per-map stage times: the status the worker publishes after each completion
    stages, seen = {k: [] for k in STAGES + ('latency_ms',)}, int(base.get('maps_completed', 0))
    for v in diags:
        done = int(v.get('maps_completed', 0))
        if done > seen:
            seen = done
            for k in stages:
                if k in v:
                    stages[k].append(float(v[k]))
    return {'size': size, 'published': count, 'publish_s': publish_s,
            'completed': len(received), 'completed_node': completed_node,
            'dropped_node': dropped_node, 'dropped_stamp': count - len(received),
            'lost': count - len(received) - dropped_node,
            'newest': bool(newest and last_completed == last),
            'latency': latencies, 'stages': stages}


def stage_split(sizes, args):
    """FastMap's encode / transformer / decode, ms per map (median over pool maps), in process:
    the model loaded in the main thread, timed in a thread of its own, as the node does. (On a
    loaded 2-core machine, torch with 2 OpenMP threads ran a 224 window several times slower, its
    threads spinning, when run in the thread that loaded the model.)"""
    from fastmap_ros.runtime.inference import FastMap
    model = FastMap(args.model or None, threads=args.threads)
    result = {}
    worker = threading.Thread(target=lambda: result.update(_stage_split(model, sizes, args)))
    worker.start()
    worker.join()
    return result


def _stage_split(model, sizes, args):
    import torch
    from fastmap_ros.completion.goals import parse_goal
    from fastmap_ros.model.layers import WINDOW
    from fastmap_ros.runtime.tiling import window_starts
    from msg_adapters import grid_values, labels_to_layers
    goal = (parse_goal(args.goal, model.layer_names) or [-1])[0]
    out = {}
    for size in sizes:
        per_map = {'encode': [], 'transformer': [], 'decode': [], 'complete_windows': []}
        for msg in map_pool(size)[1:1 + args.stage_maps]:
            layers, observed = labels_to_layers(grid_values(msg), len(model.layer_names))
            starts = window_starts(size, args.overlap)
            boxes = [(y, x) for y in starts for x in starts]  # 5 cm maps: no resampling
            lay = torch.as_tensor(np.stack([layers[:, y:y + WINDOW, x:x + WINDOW]
                                            for y, x in boxes]).astype(np.float32))
            obs = torch.as_tensor(np.stack([observed[y:y + WINDOW, x:x + WINDOW] for y, x in boxes]))
            goals = torch.full((len(boxes),), goal, dtype=torch.int64)
            model.complete_windows(lay[:1], obs[:1], goals[:1])  # warm-up
            t = time.perf_counter()
            tokens, masked = model.tokens_in(lay, obs)
            t_enc = time.perf_counter()
            model.token_probs(tokens, goals)
            t_tr = time.perf_counter()
            model.complete_windows(lay, obs, goals)
            t_all = time.perf_counter()
            whole = t_all - t_tr
            per_map['encode'].append(1e3 * (t_enc - t))
            per_map['transformer'].append(1e3 * (t_tr - t_enc))
            per_map['complete_windows'].append(1e3 * whole)
            per_map['decode'].append(1e3 * max(0.0, whole - (t_tr - t)))
        out[size] = {k: statistics.median(v) for k, v in per_map.items()}
        out[size]['windows'] = len(boxes)
    return out


def stop_under_load(client, proc, size, args):
    """SIGINT while maps keep arriving; -> seconds to exit (None: killed after STOP_S)."""
    pool = map_pool(size)[:4]
    stop = threading.Event()

    def feed():
        k = 0
        while not stop.is_set():
            client.publish(pool[k % len(pool)], (STOP_STAMP + k, 0))
            k += 1
            stop.wait(1.0 / args.rate)
    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    time.sleep(1.0)
    t = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=STOP_S)
        seconds = time.monotonic() - t
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        seconds = None
    stop.set()
    feeder.join(timeout=2.0)
    return seconds


def vitb_model(threads) -> str:
    """The ViT-B (random weights) model file of `python -m fastmap_ros bench`, made if missing."""
    from fastmap_ros.runtime.backends import user_cache_dir
    from fastmap_ros.tools.bench import work_prepare
    path = os.path.join(user_cache_dir(), 'bench', 'fastmap_vitb_random_seed0.safetensors')
    if not os.path.isfile(path):
        work_prepare({'model': path, 'config': str(ROOT / 'params' / 'fastmap_vitb.yaml'),
                      'threads': threads})
    return path


def parse_config(text, args):
    """'MODEL:BACKEND' (MODEL: default, default-context, vitb or a path) -> (label, model path or '',
    backend, node parameters). default-context: the shipped model with context_decoder:=true."""
    model, _, backend = text.rpartition(':') if ':' in text else (text, '', 'torch')
    if backend not in ('auto', 'torch', 'onnx', 'onnx-int8'):
        raise SystemExit(f'--configs {text!r}: unknown backend {backend!r}')
    path = {'default': args.model, 'default-context': args.model, 'vitb': None}.get(model, model)
    params = ['context_decoder:=true'] if model == 'default-context' else []
    return text, (vitb_model(args.threads) if path is None else path), backend, params


def ratio_table(runs) -> str:
    """End-to-end latency of every config against the first one whose model is vitb."""
    base = next((r for r in runs if r['label'].startswith('vitb')), None)
    if base is None:
        return ''
    lines = ['| config | map | latency p50 ms | mean ms | p50 speed-up vs ' + base['label'] +
             ' | mean speed-up | node ms (callback to outputs) | speed-up |', '|' + '---|' * 8]
    for r in runs:
        for res, ref in zip(r['results'], base['results']):
            if 'error' in res or 'error' in ref or not res['latency'] or not ref['latency']:
                continue
            node = [statistics.median(x['stages']['latency_ms']) if x['stages']['latency_ms'] else
                    float('nan') for x in (res, ref)]
            p50, ref_p50 = percentile(res['latency'], 50), percentile(ref['latency'], 50)
            mean, ref_mean = statistics.mean(res['latency']), statistics.mean(ref['latency'])
            lines.append(f'| {r["label"]} | {res["size"]}x{res["size"]} | {p50:.1f} | {mean:.1f} | '
                         f'{ref_p50 / p50:.2f}x | {ref_mean / mean:.2f}x | {node[0]:.1f} | '
                         f'{node[1] / node[0]:.2f}x |')
    return '\n'.join(lines)


def report(results, memory, stop_s, traceback, shm_left, stages, args, model_line):
    lines = [f'Completer node under load: {_cpu_name()}, {os.cpu_count()} cores, node threads='
             f'{args.threads}, goal {args.goal or "none"}, {args.rate:g} maps/s for '
             f'{args.duration:g} s per size, loopback DDS'
             f'{" (shared memory profile)" if args.shm_profile else ""}; {model_line}', '',
             '| map | published | completed | dropped (node) | dropped (by stamp) | lost | '
             'newest completed | latency p50 ms | p95 | p99 | max | node ms | adapters ms | '
             'model ms | post ms |', '|' + '---|' * 15]
    for r in results:
        if 'error' in r:
            lines.append(f'| {r["size"]}x{r["size"]} | {r["error"]} |' + ' |' * 13)
            continue
        lat = r['latency']
        q = [percentile(lat, p) if lat else None for p in (50, 95, 99, 100)]
        med = [statistics.median(r['stages'][k]) if r['stages'][k] else None
               for k in ('latency_ms',) + STAGES]
        lines.append(' | '.join(
            [f'| {r["size"]}x{r["size"]}', str(r['published']), str(r['completed']),
             str(r['dropped_node']), str(r['dropped_stamp']), str(r['lost']),
             'yes' if r['newest'] else 'no'] + [_fmt(x) for x in q] + [_fmt(x) for x in med])
            + ' |')
    rss = memory.rss
    lines += ['', '| node memory | MiB |', '|---|---|',
              f'| VmRSS once up (idle) | {_fmt(rss[0] if rss else None, 0)} |',
              f'| VmRSS at the end | {_fmt(rss[-1] if rss else None, 0)} |',
              f'| VmRSS max sampled / VmHWM | {_fmt(max(rss) if rss else None, 0)} / '
              f'{_fmt(memory.hwm, 0)} |', '',
              f'Stop under load (SIGINT, maps still arriving): '
              f'{"killed after %.0f s" % STOP_S if stop_s is None else "%.2f s" % stop_s}; '
              f'traceback printed: {"yes" if traceback else "no"}; Fast DDS segments left in '
              f'/dev/shm: {len(shm_left)}.']
    if stages:
        lines += ['', f'FastMap parts in this process (threads={args.threads}, node idle), ms per '
                  f'map, median of {args.stage_maps} maps:', '',
                  '| map | windows | tokenizer encode | transformer | decode | complete_windows |',
                  '|---|---|---|---|---|---|']
        for size, s in stages.items():
            lines.append(f'| {size}x{size} | {s["windows"]} | {_fmt(s["encode"])} | '
                         f'{_fmt(s["transformer"])} | {_fmt(s["decode"])} | '
                         f'{_fmt(s["complete_windows"])} |')
    lines += ['', 'latency: publish of a map here to receipt here of the completed map with its '
              'stamp (both ends in Python, over DDS); node ms: the node\'s own time from the '
              'input callback to its outputs published; adapters / model / post: the node\'s own '
              'per-map timings (diagnostics), medians. dropped (node): maps replaced before the worker took '
              'them (latest wins); by stamp: published maps whose completed map never arrived; '
              'lost: neither.']
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--rate', type=float, default=30.0, help='maps per second (default 30)')
    ap.add_argument('--duration', type=float, default=300.0, help='seconds per size (default 300)')
    ap.add_argument('--size', type=int, nargs='+', default=[224], help='cells per side (224)')
    ap.add_argument('--threads', type=int, default=2, help='node inference threads (default 2)')
    ap.add_argument('--goal', default='chair', help='goal of the node ("" = none)')
    ap.add_argument('--model', default='', help='model .safetensors (default: the shipped one)')
    ap.add_argument('--backend', default='auto', help='node backend (default auto, as the node)')
    ap.add_argument('--configs', nargs='+', default=[], metavar='MODEL:BACKEND',
                    help='several nodes one after the other in this run, e.g. default:torch '
                         'default:auto vitb:torch (vitb: ViT-B with random weights, the bench\'s); '
                         'adds a table of end-to-end speed-ups against the vitb config')
    ap.add_argument('--stages', action='store_true',
                    help='also time FastMap encode / transformer / decode in this process')
    ap.add_argument('--stage-maps', type=int, default=3, help='maps per size for --stages')
    ap.add_argument('--overlap', type=float, default=0.25, help='window overlap (node default)')
    ap.add_argument('--shm-profile', action='store_true',
                    help=f'use the Fast DDS profile {SHM_PROFILE.relative_to(ROOT)} (both ends)')
    ap.add_argument('--domain-id', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: 201 + pid %% 30)')
    args = ap.parse_args(argv)
    domain = args.domain_id if args.domain_id is not None else 201 + os.getpid() % 30
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if args.shm_profile:
        os.environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(SHM_PROFILE)
    configs = [parse_config(c, args) for c in args.configs] or [('', args.model, args.backend, [])]
    runs = []
    for k, (label, model, backend, params) in enumerate(configs):
        if label:
            print(f'== {label}', flush=True)
        runs.append(run_config(domain, args, model, backend, label, first=k * 10, params=params))
    for run in runs:
        if run['label']:
            print(f'\n### {run["label"]}\n')
        print(run['text'])
    table = ratio_table(runs)
    if table:
        print('\nEnd to end, every config against ViT-B in the same run:\n')
        print(table)
    return 0


def run_config(domain, args, model, backend, label, first, params=()):
    """One node (model, backend) and a client of its own through every --size, the stop under
    load, and its report (shared memory segments counted once both have closed)."""
    tmp = Path(tempfile.mkdtemp(prefix='fastmap_load_'))
    env = dict(os.environ, ROS_LOG_DIR=str(tmp / 'ros_log'), PYTHONUNBUFFERED='1')
    shm_before = shm_segments()
    client = Client(domain)
    layers_before = len(client.layers)
    proc, log = start_node(args, env, tmp / 'node.log', model, backend, params)
    memory = Memory(proc.pid)
    results, stop_s, stages = [], None, None
    try:
        if not client.wait(lambda: len(client.layers) > layers_before or proc.poll() is not None,
                           START_S) or proc.poll() is not None:
            raise SystemExit(f'the node did not come up:\n{(tmp / "node.log").read_text()}')
        deadline = time.monotonic() + 10.0
        while client.pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        memory.read()  # once up, idle
        memory.start()
        for k, size in enumerate(args.size):
            print(f'{size}x{size}: {args.rate:g} maps/s for {args.duration:g} s ...', flush=True)
            results.append(run_size(client, size, args, first_sec=(first + k + 1) * 1_000_000))
        memory.stop.set()
        memory.join()
        memory.read()  # at the end
        stop_s = stop_under_load(client, proc, args.size[0], args)
    finally:
        memory.stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
        client.close()
    output = (tmp / 'node.log').read_text()
    model_line = next((line.split(']: ', 1)[-1].split(';')[0] for line in output.splitlines()
                       if '[completer]: model ' in line), 'model ?')
    shm_left = shm_segments() - shm_before
    if args.stages:
        stages = stage_split(args.size, args)
    text = report(results, memory, stop_s, 'Traceback' in output, shm_left, stages, args,
                  model_line)
    problems = [line for line in output.splitlines() if '[WARN]' in line or '[ERROR]' in line]
    if problems:
        text += (f'\n\nnode log ({tmp / "node.log"}): {len(problems)} WARN/ERROR lines, first: '
                 f'{problems[0]}')
    return {'label': label, 'results': results, 'text': text}


if __name__ == '__main__':
    sys.exit(main())
