"""Backend selection for FastMap's token step (encode + transformer + softmax).

backend: 'torch' (eager fp32, the reference), 'torch-bf16' (eager, the transformer's weights and
activations in bfloat16: fast where the CPU has AMX or AVX-512 BF16, slow where it emulates them),
'onnx' (ONNX Runtime fp32), 'onnx-int8' (ONNX Runtime, dynamically quantized int8 weights) or 'auto':
export both graphs, run the accuracy gate and a short timing of every candidate on a fixed generated
input (GATE_WINDOWS windows) and take the fastest backend that passes.

Exports are made once and cached in the user's cache folder (user_cache_dir(): $FASTMAP_CACHE, else
$ROS_HOME/fastmap_ros, else $XDG_CACHE_HOME/fastmap_ros, else ~/.cache/fastmap_ros; never in the
installed package), `<stem>.<sha16>.g<version>.onnx` and `<stem>.<sha16>.g<version>.int8.onnx` with
sha16 the first 16 hex digits of the checkpoint's sha256 and version onnx_backend.GRAPH_VERSION. The
graphs also carry the full sha256 as metadata; one that does not load or match is exported again.
auto's decision is cached in `<stem>.<sha16>.g<version>.auto.json`, per thread count, core count,
library versions and CPU (model name and the instruction-set flags that change kernels: cpu_key()),
so a decision made on another CPU is not reused; not cached when an ORT backend failed. A decision
timed while the CPU was busy with other work (cpu_busy(): a robot stack starting beside the node) is
cached marked so, used while the CPU stays busy, and measured once more at the first start that finds
the CPU idle; so the measurement runs once per machine (and once more at most). Measurements take a
machine-wide lock (`<stem>.<sha16>.g<version>.auto.lock`): two nodes starting at once measure once.
The ORT backends also run the goal prior's U-Net on ONNX Runtime (fp32, runtime/prior_onnx.py), from
`<stem>.<sha16>.p<version>.prior.onnx`, and the house completion's (the same U-Net with other outputs)
from `<stem>.<sha16>.p<version>.house.onnx`; the torch backends run them on torch (select_prior()).
Nothing here is required to run: any failure logs a warning and the model runs on torch.

is_prepared() says whether a backend would load without exporting or measuring; prepare() does that
work in a child process (`python -m fastmap_ros.runtime.prepare MODEL --backend B --threads N`), so that a
running model (the node's, see FastMap(background=True)) is not traced while it serves maps.
"""
import contextlib
import fcntl
import hashlib
import json
import logging
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

from fastmap_ros import settings
from fastmap_ros.runtime import onnx_backend, prior_onnx
from fastmap_ros.runtime.onnx_backend import GRAPH_VERSION

log = logging.getLogger('fastmap_ros')

BACKENDS = settings.BACKENDS  # 'auto', 'torch', 'torch-bf16', 'onnx', 'onnx-int8'
ORT_BACKENDS = ('onnx', 'onnx-int8')
TORCH_BACKENDS = ('torch', 'torch-bf16')  # nothing to export
# dynamic int8 quantization takes one activation scale per call: run such a graph one window per call,
# so that a window's result never depends on the other windows of its batch (a map's windows, the bag
# tool's batches, the windows a map reuses from the previous one)
PER_WINDOW = ('onnx-int8',)
GATE_MIN_AGREEMENT = 0.98  # token argmax agreement with torch fp32 on masked positions
GATE_WINDOWS = 8
ENV_BACKEND = 'FASTMAP_BACKEND'  # default backend when none is passed (else 'torch')
# the model's U-Nets that the ORT backends run on ONNX Runtime (prior_onnx): FastMap attribute and
# model config key of each (the goal prior, the house-scale completion)
UNET_PARTS = {'prior': 'goal_prior', 'house': 'house_completion'}


def file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for chunk in iter(lambda: f.read(1 << 20), b''):
            h.update(chunk)
    return h.hexdigest()


def user_cache_dir() -> str:
    """The user's cache folder for exports and auto's decisions (never the installed package's)."""
    if os.environ.get('FASTMAP_CACHE'):
        return os.environ['FASTMAP_CACHE']
    if os.environ.get('ROS_HOME'):
        return os.path.join(os.environ['ROS_HOME'], 'fastmap_ros')
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'fastmap_ros')


# instruction-set flags that decide which kernels torch (oneDNN) and ONNX Runtime (MLAS) run, and so
# the timing and int8's and bfloat16's agreement: a decision made without one of them (or with one)
# does not hold for this CPU
KERNEL_FLAGS = ('avx2', 'fma', 'f16c', 'avx512', 'vnni', 'amx', 'bf16', 'fp16')


def cpu_key(cpuinfo: str = None) -> str:
    """-> 'model name|sorted kernel flags' of this CPU (from /proc/cpuinfo where there is one)."""
    if cpuinfo is None:
        try:
            with open('/proc/cpuinfo') as f:
                cpuinfo = f.read()
        except OSError:
            cpuinfo = ''
    model, flags = platform.processor() or platform.machine(), set()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(':')
        key = key.strip()
        if key == 'model name':
            model = value.strip()
        elif key in ('flags', 'Features') and not flags:  # x86, arm64
            flags = {f for f in value.split() if any(k in f for k in KERNEL_FLAGS)}
    return f'{model}|{",".join(sorted(flags))}'


def cpu_busy() -> bool:
    """Whether other work keeps the CPU's cores busy (1-minute load average at least the core count):
    a timing then says more about the load than about the backends."""
    try:
        return os.getloadavg()[0] >= (os.cpu_count() or 1)
    except OSError:
        return False


def _writable(folder: str) -> bool:
    try:
        os.makedirs(folder, exist_ok=True)
        probe = os.path.join(folder, f'.fastmap_probe{os.getpid()}')
        with open(probe, 'w'):
            pass
        os.remove(probe)
        return True
    except OSError:
        return False


def cache_paths(model_path: str, sha: str) -> dict:
    """Where the exports of this checkpoint live: the user cache, or a folder of this user's in the
    temporary directory where that is not writable."""
    stem = f'{os.path.splitext(os.path.basename(model_path))[0]}.{sha[:16]}'
    key = f'{stem}.g{GRAPH_VERSION}'
    names = {'onnx': f'{key}.onnx', 'onnx-int8': f'{key}.int8.onnx', 'decision': f'{key}.auto.json',
             **{part: f'{stem}.p{prior_onnx.PRIOR_GRAPH_VERSION}.{part}.onnx' for part in UNET_PARTS}}
    folder = user_cache_dir()
    if not _writable(folder):
        folder = os.path.join(tempfile.gettempdir(), f'fastmap_ros-{os.getuid() if hasattr(os, "getuid") else 0}')
    return {k: os.path.join(folder, v) for k, v in names.items()}


def gate_inputs(n: int = GATE_WINDOWS):
    """A fixed input for the gate and the timing: n synthetic houses, part explored; goals mix
    categories and -1 (no goal). -> (layers (n, 16, 224, 224) float32, observed (n, 224, 224) bool,
    goals (n,) int64)."""
    from fastmap_ros.model.layers import WINDOW
    from fastmap_ros.worlds.synthetic_maps import exploration, synthetic_house
    layers, observed = [], []
    for seed in range(n):
        lay, rooms = synthetic_house(seed, WINDOW, WINDOW)
        obs = exploration(rooms, WINDOW, WINDOW, steps=4, seed=seed)[1]
        layers.append(lay.astype(np.float32) * obs[None])
        observed.append(obs)
    goals = np.array([(3, -1, 5, 1, 9, -1, 15, 2)[i % 8] for i in range(n)], np.int64)
    return np.stack(layers), np.stack(observed), goals


def agreement(ref_probs, probs, masked) -> float:
    """Share of masked positions whose most likely token is the same (1.0 when none is masked)."""
    ref, got, m = (np.asarray(a) for a in (ref_probs, probs, masked))
    if not m.any():
        return 1.0
    return float((ref.argmax(-1) == got.argmax(-1))[m].mean())


class TorchRunner:
    """FastMap's own torch token step, in the runner interface (used by auto's measurement)."""

    def __init__(self, model):
        self.model = model

    def __call__(self, layers, observed, goals, conditional, min_observed):
        import torch
        m = self.model
        tokens, masked = m.tokens_in(torch.as_tensor(layers), torch.as_tensor(observed))
        return tokens, masked, m.token_probs(tokens, torch.as_tensor(goals), conditional)


class Bf16Runner:
    """The token step with the transformer in bfloat16 (a converted copy; oneDNN runs it on AMX or
    AVX-512 BF16 where the CPU has them). The encoder stays float32: token bits are signs of its
    features, and a sign near zero must not flip with the precision. One window per transformer
    call, so that a window's result never depends on its batch (kernels differ by batch size, and a
    bfloat16 rounding can follow)."""

    def __init__(self, model):
        self.model = model
        self.transformer = None  # converted on the first call, in the thread that runs the model

    def __call__(self, layers, observed, goals, conditional, min_observed):
        import copy
        import torch
        m = self.model
        if self.transformer is None:
            self.transformer = copy.deepcopy(m.transformer).to(torch.bfloat16).eval()
        with torch.no_grad():
            tokens, masked = m.tokens_in(torch.as_tensor(layers), torch.as_tensor(observed))
            goals = torch.as_tensor(goals)
            logits = torch.cat([self.transformer(tokens[i:i + 1], goals[i:i + 1] if conditional else None)
                                for i in range(len(tokens))])
            return tokens, masked, torch.softmax(logits.float(), -1)


def _versions() -> str:
    import onnxruntime
    import torch
    return f'torch={torch.__version__};ort={onnxruntime.__version__}'


def ensure_export(model, kind: str, paths: dict, sha: str, force: bool = False) -> bool:
    """Make the cached graph of this kind ('onnx', 'onnx-int8', 'prior' or 'house') unless it is there
    (or force). -> whether it was made now."""
    path = paths[kind]
    if os.path.isfile(path) and not force:
        return False
    meta = {'fastmap_sha256': sha, 'fastmap_model': os.path.basename(model.path)}
    t = time.perf_counter()
    with onnx_backend.quiet():
        if kind == 'onnx':
            onnx_backend.export_onnx(model.tokenizer, model.transformer, path, meta)
        elif kind in UNET_PARTS:
            prior_onnx.export_prior(getattr(model, kind), path, meta)
        else:
            ensure_export(model, 'onnx', paths, sha)
            onnx_backend.quantize_int8(paths['onnx'], path, meta)
    log.info('fastmap: exported %s graph %s in %.1f s', kind, path, time.perf_counter() - t)
    return True


def _open_cached(model, kind: str, paths: dict, sha: str, open_graph):
    """open_graph(path) on the cached graph of this kind; a cached file that does not load or does
    not name this checkpoint is exported again (once)."""
    fresh = ensure_export(model, kind, paths, sha)
    try:
        return open_graph(paths[kind])
    except Exception as e:  # noqa: BLE001 - truncated, corrupt or foreign file
        if fresh:
            raise
        log.warning('fastmap: cached %s unusable (%s); exporting again', paths[kind], e)
    ensure_export(model, kind, paths, sha, force=True)
    return open_graph(paths[kind])


def load_runner(model, kind: str, threads: int, paths: dict, sha: str):
    """OrtRunner on the cached graph of this kind (_open_cached)."""
    expect = {'fastmap_sha256': sha, 'fastmap_graph': GRAPH_VERSION}
    return _open_cached(model, kind, paths, sha, lambda path: onnx_backend.OrtRunner(
        path, threads, expect, per_window=kind in PER_WINDOW))


def load_prior_runner(model, threads: int, paths: dict, sha: str, part: str = 'prior'):
    """PriorRunner on the cached graph of a U-Net part ('prior' or 'house', _open_cached)."""
    expect = {'fastmap_sha256': sha, 'fastmap_prior_graph': prior_onnx.PRIOR_GRAPH_VERSION}
    return _open_cached(model, part, paths, sha, lambda path: prior_onnx.PriorRunner(path, threads, expect))


UNET_NAMES = {'prior': 'the goal prior', 'house': 'the house completion'}


def select_prior(model, backend: str, threads: int = None, export: bool = True, part: str = 'prior'):
    """-> (name, runner) for a U-Net part of a model ('prior': the goal prior, 'house': the house
    completion) whose token step runs on `backend`: ('onnx', PriorRunner) for the ORT backends,
    ('torch', None) for the torch ones and for a model without that part. export=False: only a graph
    already cached (a serving model is never traced). Never raises: an ORT problem logs a warning and
    gives ('torch', None)."""
    if getattr(model, part, None) is None or backend not in ORT_BACKENDS:
        return 'torch', None
    try:
        import torch
        threads = int(threads or torch.get_num_threads())
        sha = file_sha256(model.path)
        paths = cache_paths(model.path, sha)
        if not export and not os.path.isfile(paths[part]):
            log.warning('fastmap: no cached graph of %s (%s); it runs on torch', UNET_NAMES[part], paths[part])
            return 'torch', None
        return 'onnx', load_prior_runner(model, threads, paths, sha, part)
    except Exception as e:  # noqa: BLE001 - the U-Net runs on torch whatever went wrong here
        log.warning('fastmap: %s on ONNX Runtime failed (%s: %s); it runs on torch', UNET_NAMES[part],
                    type(e).__name__, e)
        return 'torch', None


def has_prior(model_path: str, part: str = 'prior') -> bool:
    """Whether a model file has a U-Net part ('prior', 'house'; from its metadata alone)."""
    from fastmap_ros.model.checkpoint import read_metadata
    return UNET_PARTS[part] in json.loads(read_metadata(model_path).get('config', '{}'))


def measure(runners: dict, n: int = GATE_WINDOWS, min_observed: float = 0.5, repeats: int = 5) -> dict:
    """Gate and timing of each runner on gate_inputs(n) against runners['torch'].
    -> {name: {'agreement': float, 'ms': best ms per window}}. The timed runs take turns (one of
    each runner per round) and the best of each counts, so that a load that comes and goes during
    the measurement weighs on every candidate alike."""
    layers, observed, goals = gate_inputs(n)
    names = ['torch'] + [k for k in runners if k != 'torch']
    out, ref = {}, None
    for name in names:
        _, masked, probs = runners[name](layers, observed, goals, True, min_observed)  # also the warm-up
        if ref is None:
            ref = probs
        out[name] = {'agreement': agreement(ref, probs, masked), 'ms': float('inf')}
    for _ in range(repeats):
        for name in names:
            t = time.perf_counter()
            runners[name](layers, observed, goals, True, min_observed)
            out[name]['ms'] = min(out[name]['ms'], 1000 * (time.perf_counter() - t) / n)
    return out


def choose(results: dict) -> str:
    passing = {k: v for k, v in results.items() if v['agreement'] >= GATE_MIN_AGREEMENT}
    return min(passing, key=lambda k: passing[k]['ms'])


def _read_json(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def _write_json(path: str, data: dict):
    try:
        with onnx_backend.atomic_path(path) as tmp, open(tmp, 'w') as f:
            json.dump(data, f, indent=1, sort_keys=True)
    except OSError as e:
        log.warning('fastmap: could not cache the backend decision in %s: %s', path, e)


def _cached_decision(paths: dict, sha: str, threads: int):
    """-> (the decision file's data, auto's cached entry for this checkpoint and key, or None). An
    entry timed on a busy CPU counts while the CPU is still busy; on an idle one it is measured again."""
    cached = _read_json(paths['decision'])
    entry = cached.get('decisions', {}).get(_decision_key(threads)) if cached.get('sha256') == sha else None
    if entry and entry.get('cpu_busy') and not cpu_busy():
        entry = None
    return cached, entry


@contextlib.contextmanager
def _decision_lock(paths: dict):
    """Hold the machine-wide lock of auto's measurement (a second process waits, then reads the
    decision the first one cached). Without a lock file (a read-only cache) nothing is held."""
    try:
        f = open(paths['decision'][:-len('.json')] + '.lock', 'a')
    except OSError:
        yield
        return
    with f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def decide_auto(model, threads: int, paths: dict, sha: str):
    """-> (name, runner) of auto's choice, from the cached decision or measured now."""
    cached, entry = _cached_decision(paths, sha, threads)
    if entry:
        name = entry['backend']
        log.info('fastmap: auto backend %s (cached decision in %s)', name, paths['decision'])
        return name, _runner(model, name, threads, paths, sha)
    with _decision_lock(paths):
        return _measure_auto(model, threads, paths, sha)


def _measure_auto(model, threads: int, paths: dict, sha: str):
    """decide_auto under its lock: the decision another process cached meanwhile, or measured now."""
    key = _decision_key(threads)
    cached, entry = _cached_decision(paths, sha, threads)
    if entry:
        name = entry['backend']
        log.info('fastmap: auto backend %s (cached decision in %s)', name, paths['decision'])
        return name, _runner(model, name, threads, paths, sha)
    runners, errors = {'torch': TorchRunner(model), 'torch-bf16': Bf16Runner(model)}, {}
    for kind in ORT_BACKENDS:
        try:
            runners[kind] = load_runner(model, kind, threads, paths, sha)
        except Exception as e:  # noqa: BLE001 - any failure means: not a candidate
            errors[kind] = f'{type(e).__name__}: {e}'
            log.warning('fastmap: %s backend unavailable (%s); auto leaves it out', kind, errors[kind])
    busy = cpu_busy()
    results = measure(runners, min_observed=model.min_observed)
    busy = busy or cpu_busy()
    name = choose(results)
    log.info('fastmap: auto backend %s (%s)', name, ', '.join(
        f'{k} {v["ms"]:.1f} ms/window agreement {v["agreement"]:.4f}' for k, v in results.items()))
    if busy:
        log.info('fastmap: the CPU was busy with other work during the timing; the decision is measured '
                 'again at the first start on an idle CPU')
    if errors:  # not cached: the next load tries the export again
        return name, (None if name == 'torch' else runners[name])
    data = cached if cached.get('sha256') == sha else {'sha256': sha, 'decisions': {}}
    data['decisions'][key] = {'backend': name, 'results': results, 'gate_min_agreement': GATE_MIN_AGREEMENT,
                              'gate_windows': GATE_WINDOWS, 'time': time.strftime('%Y-%m-%dT%H:%M:%S'),
                              'cpu': cpu_key(), 'cpu_busy': busy}
    _write_json(paths['decision'], data)
    return name, (None if name == 'torch' else runners[name])


def _runner(model, name: str, threads: int, paths: dict, sha: str):
    """The runner of a backend by name (None: torch, FastMap's own path)."""
    if name == 'torch':
        return None
    if name == 'torch-bf16':
        return Bf16Runner(model)
    return load_runner(model, name, threads, paths, sha)


def _decision_key(threads: int) -> str:
    # the candidates are part of the key: a decision made without one of them is made again; the CPU
    # too: a cache folder may be shared (a home folder on several machines, a copied image)
    return (f'threads={threads};cpus={os.cpu_count()};cpu={cpu_key()};{_versions()};'
            f'candidates={",".join(BACKENDS[1:])}')


def is_prepared(model_path: str, backend: str, threads: int) -> bool:
    """True when select_backend(backend) needs no export and no measurement: the graph (and for
    auto its cached decision for these threads, cores, versions and CPU) is there."""
    if backend in TORCH_BACKENDS:
        return True
    try:
        sha = file_sha256(model_path)
        paths = cache_paths(model_path, sha)

        def graphs(name):  # an ORT backend's graph, and each U-Net's where the model has it
            return os.path.isfile(paths[name]) and all(
                not has_prior(model_path, part) or os.path.isfile(paths[part]) for part in UNET_PARTS)
        if backend in ORT_BACKENDS:
            return graphs(backend)
        _, entry = _cached_decision(paths, sha, threads)
        return bool(entry) and (entry['backend'] in TORCH_BACKENDS or graphs(entry['backend']))
    except Exception:  # noqa: BLE001 - anything odd: not prepared
        return False


def package_child(module: str, *args) -> tuple:
    """-> (argv, env) that run `python -m module args` on this very fastmap_ros package: -P keeps
    the child's working directory off sys.path (a source tree there must not shadow an installed
    package) and PYTHONPATH leads to the folder this package was imported from."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    path = os.environ.get('PYTHONPATH')
    env = dict(os.environ, PYTHONPATH=root + (os.pathsep + path if path else ''))
    return [sys.executable, '-P', '-m', module, *args], env


def prepare(model_path: str, backend: str, threads: int, timeout: float = 600.0,
            started=None):
    """Make the exports (and auto's decision) of a backend in a child process. -> the backend to
    run now (for auto the child's choice, also when it was not cached), or None on failure.
    started(proc): called with the child's Popen (to kill it when the caller stops first)."""
    cmd, env = package_child('fastmap_ros.runtime.prepare', model_path, '--backend', backend,
                             '--threads', str(threads), '--parent', str(os.getpid()))
    try:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    except OSError as e:
        log.warning('fastmap: preparing backend %s failed: %s', backend, e)
        return None
    if started is not None:
        started(proc)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        log.warning('fastmap: preparing backend %s took over %.0f s; stopped it', backend, timeout)
        return None
    if proc.returncode < 0:  # killed: the caller stops
        return None
    if proc.returncode != 0:
        log.warning('fastmap: preparing backend %s failed: %s', backend,
                    (err.strip().splitlines() or [f'exit {proc.returncode}'])[-1])
        return None
    if backend != 'auto':
        return backend if is_prepared(model_path, backend, threads) else None
    # auto: the child's choice (runtime.prepare's last line), whose graph it left in the cache; its
    # decision itself may be uncached (a busy CPU), and is measured again at the next start
    chosen = (out.strip().splitlines() or [''])[-1].rpartition('backend ')[2].strip()
    if chosen in TORCH_BACKENDS:
        return chosen
    if chosen in ORT_BACKENDS and os.path.isfile(cache_paths(model_path, file_sha256(model_path))[chosen]):
        return chosen  # (its prior graph too, or the prior stays on torch: select_prior says so)
    return None


def select_backend(model, backend: str = None, threads: int = None):
    """-> (name, runner): runner is None for torch (FastMap's own path), else a callable
    (layers, observed, goals, conditional, min_observed) -> (tokens, masked, probs) torch tensors.
    Never raises for an ORT problem: it logs a warning and returns ('torch', None)."""
    if not backend:
        backend = os.environ.get(ENV_BACKEND) or 'torch'
        if backend not in BACKENDS:
            log.warning('fastmap: $%s=%r is not one of %s; running on torch', ENV_BACKEND, backend, BACKENDS)
            return 'torch', None
    if backend not in BACKENDS:
        raise ValueError(f'backend must be one of {BACKENDS}, not {backend!r}')
    if backend == 'torch':
        return 'torch', None
    try:
        import torch
        threads = int(threads or torch.get_num_threads())
        sha = file_sha256(model.path)
        paths = cache_paths(model.path, sha)
        if backend == 'auto':
            return decide_auto(model, threads, paths, sha)
        return backend, _runner(model, backend, threads, paths, sha)
    except Exception as e:  # noqa: BLE001 - the node must start whatever went wrong here
        log.warning('fastmap: backend %s failed (%s: %s); running on torch', backend, type(e).__name__, e)
        return 'torch', None
