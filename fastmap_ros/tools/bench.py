"""`python -m fastmap_ros bench`: CPU speed of each backend, as a markdown table for the README.

For the shipped model (or --model) and for the paper's ViT-B config (random weights, made once
and kept in the user cache), each backend runs in a subprocess of its own, one after another, on
the same generated inputs: ms per 224 x 224 map at batch 1 (median and p90 over --repeats), the
ratio to eager torch fp32 ViT-B, the peak RSS of that process, its start-up (interpreter, imports and
model load, from spawn to ready) and ms per map of 224, 448 and 896 cells through
tiling.complete_map. A first subprocess per model makes the ONNX exports and auto's decision
(cached, see backends.py) and reports the accuracy gate. Timings are measurements, never asserted.
"""
import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

BACKEND_ORDER = ('torch', 'torch-bf16', 'onnx', 'onnx-int8', 'auto')
READY = 'FASTMAP_BENCH_READY'
GOAL = 3  # couch: every timed window and map is conditioned on it


# ---------------------------------------------------------------- worker (one subprocess each)

def _synthetic(size: int, seed: int = 0):
    """A partly explored synthetic house of size x size cells at the model's resolution."""
    from fastmap_ros.worlds.synthetic_maps import exploration, synthetic_house
    layers, rooms = synthetic_house(seed, size, size)
    observed = exploration(rooms, size, size, steps=4, seed=seed)[1]
    return layers.astype('float32') * observed[None], observed


def _peak_rss_mib() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def _timed(fn, repeats: int, warmup: int = 1) -> list:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        out.append(1000 * (time.perf_counter() - t))
    return out


def work_prepare(job: dict) -> dict:
    """Make the model file (from a config, random weights) if asked and missing, then the exports and
    auto's decision; -> the decision's measurements (accuracy gate per backend)."""
    if job.get('config') and not os.path.isfile(job['model']):
        import torch
        from fastmap_ros.model.checkpoint import build_tokenizer, build_transformer, save_model
        from fastmap_ros.model.config import load_config
        cfg = load_config(job['config'])
        torch.manual_seed(0)
        os.makedirs(os.path.dirname(job['model']), exist_ok=True)
        save_model(job['model'], cfg, build_tokenizer(cfg), build_transformer(cfg), {'variant': 'random-bench'})
    from fastmap_ros.runtime import backends
    from fastmap_ros.runtime.inference import FastMap
    model = FastMap(job['model'], threads=job['threads'], backend='auto')
    sha = backends.file_sha256(model.path)
    data = backends._read_json(backends.cache_paths(model.path, sha)['decision'])
    entries = [v for k, v in data.get('decisions', {}).items() if k.startswith(f'threads={job["threads"]};')]
    return {'name': model.name, 'params': model.num_params, 'auto': model.backend,
            'gate': entries[-1] if entries else {}}


def work_run(job: dict) -> dict:
    from fastmap_ros.runtime.inference import FastMap
    from fastmap_ros.runtime.tiling import complete_map
    model = FastMap(job['model'], threads=job['threads'], backend=job['backend'])
    print(READY, flush=True)
    layers, observed = _synthetic(224)
    ms = _timed(lambda: model.complete_windows(layers[None], observed[None], [GOAL]), job['repeats'], warmup=2)
    out = {'got': model.backend, 'ms': ms, 'rss_mib': _peak_rss_mib(), 'maps': {}}
    for size in job['sizes']:
        lay, obs = _synthetic(size, seed=1)
        out['maps'][str(size)] = statistics.median(_timed(
            lambda: complete_map(model, lay, obs, 0.05, goals=(GOAL,)), job['map_repeats']))
    out['rss_maps_mib'] = _peak_rss_mib()
    return out


def worker(job: dict) -> int:
    result = {'prepare': work_prepare, 'run': work_run}[job['task']](job)
    print(json.dumps(result), flush=True)
    return 0


# ---------------------------------------------------------------- parent

def spawn(job: dict, timeout: float = 3600) -> dict:
    """Run one worker; -> its result, plus 'startup_s' (spawn to ready) for run jobs."""
    t0 = time.perf_counter()
    from fastmap_ros.runtime.backends import package_child
    cmd, env = package_child('fastmap_ros.tools.bench', '--worker', json.dumps(job))
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    startup, last = None, ''
    for line in proc.stdout:
        if line.strip() == READY and startup is None:
            startup = time.perf_counter() - t0
        elif line.strip():
            last = line.strip()
    err = proc.stderr.read()
    if proc.wait(timeout) != 0:
        return {'error': (err.strip().splitlines() or ['exit %d' % proc.returncode])[-1]}
    result = json.loads(last)
    if startup is not None:
        result['startup_s'] = startup
    return result


def _p90(xs: list) -> float:
    s = sorted(xs)
    return s[max(0, -(-9 * len(s) // 10) - 1)]


def _cpu_name() -> str:
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _versions() -> str:
    from importlib.metadata import PackageNotFoundError, version
    out = []
    for pkg in ('torch', 'onnxruntime'):
        try:
            out.append(f'{pkg} {version(pkg)}')
        except PackageNotFoundError:
            out.append(f'{pkg} missing')
    return ', '.join(out)


def _fmt(x, digits=1):
    return '-' if x is None else f'{x:.{digits}f}'


def table(rows: list, gates: dict, args, baseline: tuple) -> str:
    base_label, base_ms = baseline
    sizes = args.sizes
    lines = [f'FastMap CPU inference: {_cpu_name()}, {os.cpu_count()} cores visible, threads={args.threads}, '
             f'{_versions()}; batch 1, goal token on, median of {args.repeats} runs per map '
             f'(maps: median of {args.map_repeats}).', '',
             '| model | backend | ms/map median | ms/map p90 | speed-up vs ' + base_label
             + ' | peak RSS MiB | start-up s | ' + ' | '.join(f'{s}x{s} ms' for s in sizes)
             + ' | gate agreement |',
             '|' + '---|' * (8 + len(sizes))]
    for r in rows:
        res = r['result']
        if 'error' in res:
            lines.append(f'| {r["model"]} | {r["backend"]} | failed: {res["error"][:80]} |'
                         + ' |' * (6 + len(sizes)))
            continue
        backend = r['backend'] if res['got'] == r['backend'] else f'{r["backend"]} (ran {res["got"]})'
        if r['backend'] == 'auto':
            backend = f'auto → {res["got"]}'
        med, p90 = statistics.median(res['ms']), _p90(res['ms'])
        agree = gates.get(r['model'], {}).get('results', {}).get(res['got'], {}).get('agreement')
        lines.append(' | '.join([
            f'| {r["model"]}', backend, _fmt(med), _fmt(p90),
            _fmt(base_ms / med if base_ms else None, 2) + ('x' if base_ms else ''),
            _fmt(res['rss_mib'], 0), _fmt(res.get('startup_s'), 2)]
            + [_fmt(res['maps'].get(str(s)), 0) for s in sizes] + [_fmt(agree, 4)]) + ' |')
    lines += ['', 'gate agreement: token argmax agreement with torch fp32 on masked positions of a fixed '
              'generated input (8 windows), the gate auto applies (>= 0.98). Peak RSS after the batch-1 runs; '
              'start-up from spawning python to a loaded model (exports cached).']
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(prog='python -m fastmap_ros bench', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--repeats', type=int, default=20, help='batch-1 runs per backend (default 20)')
    ap.add_argument('--map-repeats', type=int, default=3, help='complete_map runs per size (default 3)')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--skip-vitb', action='store_true', help='only the default model')
    ap.add_argument('--model', default=None, help='model .safetensors (default: the shipped model)')
    ap.add_argument('--backends', default=','.join(BACKEND_ORDER), help='comma list of ' + ','.join(BACKEND_ORDER))
    ap.add_argument('--sizes', default='224,448,896', help='map sides in cells for complete_map, comma list')
    ap.add_argument('--output', default=None, help='also write the markdown table to this file')
    ap.add_argument('--worker', default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(json.loads(args.worker))
    args.sizes = [int(s) for s in args.sizes.split(',') if s]
    chosen = [b for b in args.backends.split(',') if b]
    unknown = set(chosen) - set(BACKEND_ORDER)
    if unknown:
        ap.error(f'unknown backends {sorted(unknown)}')
    from fastmap_ros.runtime.backends import user_cache_dir  # light: the parent never imports torch
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # fastmap_ros
    models = [('default', args.model or os.path.join(package, 'model', 'weights', 'fastmap_default.safetensors'),
               None)]
    if not args.skip_vitb:
        models.append(('ViT-B (random)',
                       os.path.join(user_cache_dir(), 'bench', 'fastmap_vitb_random_seed0.safetensors'),
                       os.path.join(os.path.dirname(package), 'params', 'fastmap_vitb.yaml')))
    rows, gates = [], {}
    for label, path, config in models:
        print(f'[bench] {label}: exports and auto decision ...', file=sys.stderr, flush=True)
        prep = spawn({'task': 'prepare', 'model': path, 'config': config, 'threads': args.threads})
        if 'error' in prep:
            print(f'[bench] {label}: prepare failed: {prep["error"]}', file=sys.stderr)
        if 'name' in prep:
            label = f'{label} {prep["name"]} {prep.get("params", 0) / 1e6:.1f}M'.strip()
        gates[label] = prep.get('gate', {})
        for backend in chosen:
            print(f'[bench] {label}: {backend} ...', file=sys.stderr, flush=True)
            job = {'task': 'run', 'model': path, 'backend': backend, 'threads': args.threads,
                   'repeats': args.repeats, 'map_repeats': args.map_repeats, 'sizes': args.sizes}
            rows.append({'model': label, 'backend': backend, 'result': spawn(job)})
    base = [r for r in rows if r['backend'] == 'torch' and 'error' not in r['result']]
    base = ([r for r in base if r['model'].startswith('ViT-B')] or base)[:1]
    baseline = ((f'{base[0]["model"].split()[0]} torch fp32', statistics.median(base[0]['result']['ms']))
                if base else ('torch fp32', None))
    text = table(rows, gates, args, baseline)
    print(text)
    if args.output:
        with open(args.output, 'w') as f:
            f.write(text + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
