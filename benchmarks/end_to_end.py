#!/usr/bin/env python3
"""The installed completer end to end against the eager ViT-B reference, in one run (issue 13).

    python benchmarks/end_to_end.py [--maps 60] [--size 224] [--rate 10 --duration 60] [--params ...]

Starts <venv>/lib/fastmap_ros/completer with its defaults (plus --params, e.g. context_decoder:=false)
as a child process, waits until its backend is ready (auto prepares ONNX Runtime in the background),
then from this process:
1. times the ViT-B reference (fastmap_ros/tools/vitb_reference.py: eager torch fp32, batch 1, the
   node's thread count) in this process while the node is idle;
2. publishes --maps label grids of size x size cells (a synthetic exploration, a different map each
   time), each after the previous one's completed map arrived, and records publish -> completed map;
3. times the ViT-B reference again; the ratio is taken against the mean of the two medians;
4. with --rate, publishes at that rate for --duration s without waiting and counts maps completed
   and dropped (the node's diagnostics maps_dropped, and stamps that never came back).
Not a test: nothing is asserted; figures depend on the machine and what else runs on it.
"""
import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from node_process import Client, start_completer, stamp_of  # noqa: E402
from test_node_process import label_grid  # noqa: E402

from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels  # noqa: E402
from fastmap_ros.tools import vitb_reference  # noqa: E402


def _stats(ms):
    ms = sorted(ms)
    return {'p50': statistics.median(ms), 'mean': statistics.fmean(ms),
            'p95': ms[min(len(ms) - 1, int(round(0.95 * (len(ms) - 1))))], 'n': len(ms)}


def _maps(size, count):
    out, seed = [], 0
    while len(out) < count:
        _, labels, masks = explore_sequence(seed, size, size)
        out += [partial_labels(labels, m) for m in masks[1:]]
        seed += 1
    return out[:count]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--maps', type=int, default=60)
    ap.add_argument('--size', type=int, default=224)
    ap.add_argument('--threads', type=int, default=2, help='the node\'s threads and the reference\'s')
    ap.add_argument('--vitb-repeats', type=int, default=20)
    ap.add_argument('--rate', type=float, default=0.0, help='then publish at this rate (Hz) ...')
    ap.add_argument('--duration', type=float, default=60.0, help='... for this long (s)')
    ap.add_argument('--params', nargs='*', default=[], help='more node parameters, e.g. context_decoder:=false')
    args = ap.parse_args(argv)
    grids = _maps(args.size, args.maps)
    reference = vitb_reference.build()
    with tempfile.TemporaryDirectory() as tmp:
        params = [f'threads:={args.threads}', *args.params]
        node = start_completer(Path(tmp), *params)
        client = Client(node.domain, diagnostics=True)
        try:
            if 'preparing' in node.wait_line('model '):
                node.wait_line('from now on', timeout=900)  # the background backend is ready
            startup = node.wait_line('model ').split(': ', 1)[-1].strip()
            client.publish_map(label_grid(grids[0], (1, 0)))  # warm-up
            before = statistics.median(vitb_reference.forward_ms(args.threads, args.vitb_repeats, model=reference))
            latency = []
            for i, grid in enumerate(grids):
                msg = label_grid(grid, (10 + i, 0))
                t0 = time.perf_counter()
                client.publish_map(msg)
                latency.append((time.perf_counter() - t0) * 1e3)
            node_side = _node_side(client, len(grids))
            after = statistics.median(vitb_reference.forward_ms(args.threads, args.vitb_repeats, model=reference))
            load = _load(client, grids, args.rate, args.duration) if args.rate > 0 else None
        finally:
            client.close()
            node.stop()
    s, vitb = _stats(latency), (before + after) / 2
    print(f'node: {startup[:160]}...')
    print(f'{args.size} x {args.size} label grids, {s["n"]} maps, node parameters: {" ".join(params)}\n')
    print('| what | p50 ms | mean ms | p95 ms | ViT-B / it (p50) | ViT-B / it (mean) |')
    print('|---|---|---|---|---|---|')
    print(f'| ViT-B reference, eager fp32 (before {before:.1f}, after {after:.1f}) | {vitb:.1f} | | | 1.00x | |')
    print(f'| node end to end (publish -> completed map) | {s["p50"]:.1f} | {s["mean"]:.1f} | {s["p95"]:.1f} '
          f'| {vitb / s["p50"]:.2f}x | {vitb / s["mean"]:.2f}x |')
    if node_side:
        own = node_side['latency_ms']
        print(f'| node side, its own /diagnostics: receipt -> grids published | {own["p50"]:.1f} | '
              f'{own["mean"]:.1f} | {own["p95"]:.1f} | | |')
        print('node-side medians, ms: ' + ', '.join(f'{k} {v["p50"]:.1f}' for k, v in node_side.items()))
    if load:
        print(f'\nat {args.rate:g} maps/s for {args.duration:g} s: {load["published"]} published, '
              f'{load["completed"]} completed, {load["missing"]} not completed (dropped); '
              f'latency p50 {load["p50"]:.1f} ms, p95 {load["p95"]:.1f} ms')
    return 0


def _node_side(client, count, timeout=10.0):
    """The node's own figures of the last `count` maps, from the /diagnostics it publishes after each
    one (latency_ms: receipt -> grids published; model_ms, adapters_ms, post_ms) -> {key: stats}."""
    deadline = time.monotonic() + timeout
    per_map = {}
    while time.monotonic() < deadline:
        with client.diag.cond:
            msgs = list(client.diag.msgs)
        for msg in msgs:
            for status in msg.status:
                v = {kv.key: kv.value for kv in status.values}
                if 'maps_completed' in v and 'model_ms' in v:
                    per_map[int(v['maps_completed'])] = v
        done = sorted(per_map)[-count:]
        if len(done) >= count:
            break
        time.sleep(0.1)
    if not per_map:
        return {}
    rows = [per_map[k] for k in sorted(per_map)[-count:]]
    return {key: _stats([float(r[key]) for r in rows if key in r])
            for key in ('latency_ms', 'model_ms', 'adapters_ms', 'post_ms') if any(key in r for r in rows)}


def _load(client, grids, rate, duration):
    """Publish at `rate` Hz without waiting; -> counts, and the latency of the maps that came back."""
    client.wait_connected(client.maps)
    inbox = client.inbox['completed_map']
    start = inbox.mark()
    sent, k = {}, 0
    t_end = next_t = time.perf_counter()
    t_end += duration
    while time.perf_counter() < t_end:
        msg = label_grid(grids[k % len(grids)], (100000 + k, 0))
        sent[stamp_of(msg)] = time.perf_counter()
        client.maps.publish(msg)
        k += 1
        next_t += 1.0 / rate
        time.sleep(max(0.0, next_t - time.perf_counter()))
    last = max(sent)
    inbox.wait(lambda m: stamp_of(m) == last, start, 30.0)  # the newest map is always completed
    got = {}
    for msg, t in zip(inbox.msgs[start:], inbox.times[start:]):
        got.setdefault(stamp_of(msg), t)
    lat = sorted((got[s] - t) * 1e3 for s, t in sent.items() if s in got)
    return {'published': len(sent), 'completed': len(lat), 'missing': len(sent) - len(lat),
            'p50': statistics.median(lat), 'p95': lat[int(round(0.95 * (len(lat) - 1)))]}


if __name__ == '__main__':
    sys.exit(main())
