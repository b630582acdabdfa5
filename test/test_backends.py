"""ONNX Runtime backends: accuracy gate, torch equality, dynamic batch, export cache, fallback.

Accuracy is checked on a copy of the shipped model (its logits separate, so a rounding of another
kernel does not flip an argmax the way the flat logits of a random model do), exported once for the
module; the plumbing (cache, fallback, background switch) on one small random model, exported once,
and the other cache tests stand in a fake exporter that copies that graph, so no test exports twice.
Nothing here depends on the CPU's kernels: fp32 graphs are compared with float tolerances, int8 and
the gate by what the code decides from the agreement it measures."""
import logging
import os
import shutil
import tempfile
import threading
import time

import numpy as np
import pytest
import torch

from fastmap_ros.model.checkpoint import DEFAULT_MODEL
from fastmap_ros.runtime import backends, onnx_backend
from fastmap_ros.runtime.backends import gate_inputs
from fastmap_ros.runtime.inference import FastMap
from model_fixtures import make_tiny_model

# onnx fp32 against torch fp32 on the shipped model: 1.0 measured on an AVX2 and an AMX CPU; the
# gate is 0.98, so this leaves a margin for a rare near-tie
FP32_MIN_AGREEMENT = 0.99
# dynamic int8 against torch fp32 on the shipped model: 0.93 on an AVX2-only CPU (u8s8 kernels
# without VNNI), higher with VNNI/AMX; a broken quantization (scales, zero points) is near chance
INT8_MIN_AGREEMENT = 0.85


@pytest.fixture(scope='module')
def small(tmp_path_factory):
    """-> torch and onnx FastMaps on one random model of model_fixtures' tiny config (dim 32, 1 layer,
    2 heads), exported once."""
    path = make_tiny_model(tmp_path_factory.mktemp('small') / 'small.safetensors')
    models = {name: FastMap(path, threads=1, backend=name) for name in ('torch', 'onnx')}
    assert {k: m.backend for k, m in models.items()} == {k: k for k in models}
    return models


@pytest.fixture(scope='module')
def shipped(tmp_path_factory):
    """-> torch, onnx and onnx-int8 FastMaps on a copy of the shipped model (its exports land in
    the copy's folder), exported once."""
    path = shutil.copy(DEFAULT_MODEL, tmp_path_factory.mktemp('shipped') / 'shipped.safetensors')
    models = {name: FastMap(str(path), threads=1, backend=name) for name in ('torch', 'onnx', 'onnx-int8')}
    assert {k: m.backend for k, m in models.items()} == {k: k for k in models}
    return models


def _close_share(a, b, atol):
    """Share of values of a and b within atol (a token bit of a sign near zero may flip between two
    libraries' kernels, and then its patch differs; every other value is equal to rounding)."""
    return float(np.mean(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)) <= atol))


@pytest.fixture(scope='module')
def gate():
    return backends.gate_inputs()


def _step(model, layers, observed, goals, conditional=True):
    """The pluggable token step of a FastMap, whatever its backend."""
    runner = model._runner or backends.TorchRunner(model)
    return runner(torch.as_tensor(layers), torch.as_tensor(observed), torch.as_tensor(goals), conditional,
                  model.min_observed)


def test_accuracy_gate_on_fixed_input(shipped, gate):
    layers, observed, goals = gate
    tokens, masked, ref = _step(shipped['torch'], layers, observed, goals)
    assert 0.2 < masked.float().mean() < 0.9 and (goals == -1).any() and (goals >= 1).any()
    fp32 = _step(shipped['onnx'], layers, observed, goals)
    int8 = _step(shipped['onnx-int8'], layers, observed, goals)
    # the mask is exact in any library: a patch's observed share is a sum of 0/1 over 256 cells
    # divided by a power of two; the encoder stays fp32 in both graphs, its token bits are signs
    assert torch.equal(fp32[1], masked) and torch.equal(int8[1], masked)
    assert (fp32[0] == tokens).float().mean() >= 0.999 and (int8[0] == tokens).float().mean() >= 0.999
    a32 = backends.agreement(ref, fp32[2], masked)
    a8 = backends.agreement(ref, int8[2], masked)
    print(f'gate agreement on {masked.sum()} masked tokens: onnx {a32:.4f}, onnx-int8 {a8:.4f}')
    assert a32 >= FP32_MIN_AGREEMENT
    assert _close_share(fp32[2], ref, 1e-4) >= 0.999
    assert a8 >= INT8_MIN_AGREEMENT
    # what the gate decides from these agreements: int8, made the fastest here, is taken only when
    # it agrees on at least GATE_MIN_AGREEMENT of the masked tokens (the CPU decides which case)
    results = {'torch': {'agreement': 1.0, 'ms': 10.0}, 'onnx': {'agreement': a32, 'ms': 8.0},
               'onnx-int8': {'agreement': a8, 'ms': 4.0}}
    assert backends.choose(results) == ('onnx-int8' if a8 >= backends.GATE_MIN_AGREEMENT else 'onnx')


def test_complete_windows_match_torch(shipped, gate):
    layers, observed, goals = gate
    ref = shipped['torch'].complete_windows(layers[:3], observed[:3], goals[:3])
    got = shipped['onnx'].complete_windows(layers[:3], observed[:3], goals[:3])
    for r, g in zip(ref, got):
        assert g.dtype == np.float32 and g.shape == r.shape
        assert _close_share(g, r, 1e-3) >= 0.999
    probs, gl = shipped['onnx-int8'].complete_windows(layers[:3], observed[:3], goals[:3])
    for k in range(3):  # paste-back
        assert np.array_equal(probs[k][:, observed[k]], layers[k][:, observed[k]])
    assert 0 <= probs.min() and probs.max() <= 1 and 0 <= gl.min() and gl.max() <= 1


def test_unconditional_and_mixed_goals_equal_torch(shipped, gate):
    layers, observed, goals = gate
    layers, observed = layers[:2], observed[:2]
    for conditional, g in ((False, [3, 9]), (True, [-1, 4]), (True, [-1, -1]), (True, [2, 15])):
        g = np.array(g)
        _, masked, ref = _step(shipped['torch'], layers, observed, g, conditional)
        _, _, got = _step(shipped['onnx'], layers, observed, g, conditional)
        assert _close_share(got, ref, 1e-4) >= 0.999, (conditional, g)
        assert backends.agreement(ref, got, masked) >= FP32_MIN_AGREEMENT, (conditional, g)
    # unconditional ignores the goals, as torch does: OrtRunner feeds -1 for every goal then, so the
    # session gets the very same input twice (equal by construction)
    a = _step(shipped['onnx'], layers, observed, np.array([3, 9]), False)[2]
    b = _step(shipped['onnx'], layers, observed, np.array([5, 1]), False)[2]
    assert torch.equal(a, b)


def test_the_ort_backends_run_the_shipped_prior_on_onnx_runtime(shipped):
    """The shipped model's goal prior: on ONNX Runtime with onnx and onnx-int8 (fp32 both), on torch
    with torch, and the same probabilities to float rounding on a generated partial map."""
    from fastmap_ros.runtime.house_prior import category_probabilities
    from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
    assert {k: m.prior_backend for k, m in shipped.items()} == {'torch': 'torch', 'onnx': 'onnx', 'onnx-int8': 'onnx'}
    _, house, masks = explore_sequence(3, 200, 260)
    labels = np.asarray(partial_labels(house, masks[1]))
    ref = category_probabilities(shipped['torch'].prior, labels, 0.05)
    for name in ('onnx', 'onnx-int8'):
        got = category_probabilities(shipped[name].prior, labels, 0.05, shipped[name].prior_logits)
        assert np.abs(got - ref).max() < 1e-4, name


def test_dynamic_batch(shipped, gate):
    layers, observed, goals = gate
    whole = _step(shipped['onnx'], layers, observed, goals)[2]
    assert whole.shape == (len(goals), 196, 512)
    for lo, hi in ((0, 1), (1, 4), (3, 8)):
        part = _step(shipped['onnx'], layers[lo:hi], observed[lo:hi], goals[lo:hi])[2]
        assert part.shape[0] == hi - lo
        # kernels may differ by batch size: equal to float rounding, not bit for bit
        assert _close_share(part, whole[lo:hi], 1e-4) >= 0.999
    tiled = np.concatenate([layers] * 5)  # 40 windows: tiles x goals in one batch
    out = _step(shipped['onnx-int8'], tiled, np.concatenate([observed] * 5), np.concatenate([goals] * 5))[2]
    assert out.shape == (40, 196, 512)
    # int8 runs one window per session call (PER_WINDOW), so a window's result is that of the same
    # call alone: the same graph on the same input
    alone = _step(shipped['onnx-int8'], layers[2:3], observed[2:3], goals[2:3])[2]
    assert torch.equal(out[8 + 2], alone[0])


def _fake_exporter(small, calls):
    """An export_onnx stand-in that copies the fixture's graph and stamps the requested metadata."""
    source = small['onnx']._runner.path

    def export(tokenizer, transformer, path, meta=None):
        calls.append(path)
        shutil.copy(source, path)
        onnx_backend._set_metadata(path, dict(meta or {}, fastmap_graph=onnx_backend.GRAPH_VERSION))
        return path
    return export


def test_export_cache_reuse_and_hash_change(small, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(onnx_backend, 'export_onnx', _fake_exporter(small, calls))
    path = make_tiny_model(tmp_path / 'm.safetensors', seed=0)
    first = FastMap(path, threads=1, backend='onnx-int8')
    assert first.backend == 'onnx-int8' and len(calls) == 1
    sha = backends.file_sha256(path)
    assert not any(f.endswith('.onnx') for f in os.listdir(tmp_path))  # nothing beside the model
    files = sorted(os.listdir(backends.user_cache_dir()))
    assert f'm.{sha[:16]}.g{onnx_backend.GRAPH_VERSION}.onnx' in files
    assert f'm.{sha[:16]}.g{onnx_backend.GRAPH_VERSION}.int8.onnx' in files
    for backend in ('onnx', 'onnx-int8'):  # second loads: no export
        assert FastMap(path, threads=1, backend=backend).backend == backend
    assert len(calls) == 1
    make_tiny_model(path, seed=1)  # new weights in the same file: a new hash, a new export
    assert FastMap(path, threads=1, backend='onnx').backend == 'onnx' and len(calls) == 2
    assert backends.file_sha256(path)[:16] in os.path.basename(calls[-1])


def test_corrupt_cached_graph_is_exported_again(small, tmp_path, monkeypatch, caplog):
    calls = []
    monkeypatch.setattr(onnx_backend, 'export_onnx', _fake_exporter(small, calls))
    path = make_tiny_model(tmp_path / 'm.safetensors')
    paths = backends.cache_paths(path, backends.file_sha256(path))
    with open(paths['onnx'], 'wb') as f:
        f.write(b'not an onnx file')
    with caplog.at_level(logging.WARNING, logger='fastmap_ros'):
        assert FastMap(path, threads=1, backend='onnx').backend == 'onnx'
    assert len(calls) == 1 and 'exporting again' in caplog.text


def test_auto_decision_is_cached(small, tmp_path, monkeypatch):
    """The measurement runs, with agreements and timings made up so that the answer is known:
    onnx-int8 the fastest but under the gate, onnx faster than torch and torch-bf16 -> onnx; the
    second load reads the decision."""
    calls, measured = [], []
    monkeypatch.setattr(onnx_backend, 'export_onnx', _fake_exporter(small, calls))
    monkeypatch.setattr(backends, 'cpu_busy', lambda: False)
    real_measure = backends.measure

    def measure(*args, **kwargs):
        measured.append(1)
        results = real_measure(*args, **kwargs)
        assert set(results) == {'torch', 'torch-bf16', 'onnx', 'onnx-int8'}
        # agreements too: the real ones depend on the CPU's kernels (and here on a random model)
        for name, ms, agree in (('torch', 10.0, 1.0), ('torch-bf16', 9.0, 0.99), ('onnx', 8.0, 0.999),
                                ('onnx-int8', 4.0, backends.GATE_MIN_AGREEMENT - 0.01)):
            results[name].update(ms=ms, agreement=agree)
        return results
    monkeypatch.setattr(backends, 'measure', measure)
    path = make_tiny_model(tmp_path / 'm.safetensors')
    first = FastMap(path, threads=1, backend='auto')
    assert first.backend == 'onnx' and measured == [1] and len(calls) == 1
    second = FastMap(path, threads=1, backend='auto')
    assert second.backend == 'onnx' and measured == [1] and len(calls) == 1
    data = backends._read_json(backends.cache_paths(path, backends.file_sha256(path))['decision'])
    (entry,) = data['decisions'].values()
    assert entry['backend'] == 'onnx' and entry['results']['onnx']['agreement'] == 0.999
    assert entry['cpu'] == backends.cpu_key() and backends.is_prepared(path, 'auto', 1)
    # the same cache on another CPU (a shared home folder, a copied image): measured again
    monkeypatch.setattr(backends, 'cpu_key', lambda cpuinfo=None: 'Intel(R) Xeon(R) Platinum|amx_bf16,avx512f')
    assert not backends.is_prepared(path, 'auto', 1)
    assert FastMap(path, threads=1, backend='auto').backend == 'onnx' and measured == [1, 1]
    data = backends._read_json(backends.cache_paths(path, backends.file_sha256(path))['decision'])
    assert sorted(e['cpu'] for e in data['decisions'].values()) == sorted(
        [entry['cpu'], 'Intel(R) Xeon(R) Platinum|amx_bf16,avx512f'])


def test_auto_decision_made_on_a_busy_cpu_is_measured_once_more_on_an_idle_one(small, tmp_path, monkeypatch):
    """Timed under load (a robot stack starting): cached and used while the CPU stays busy, so the
    measurement does not run at every start; measured again at the first idle start, then cached."""
    measured, busy = [], [True]
    monkeypatch.setattr(onnx_backend, 'export_onnx', _fake_exporter(small, []))
    monkeypatch.setattr(backends, 'cpu_busy', lambda: busy[0])
    monkeypatch.setattr(backends, 'measure', lambda runners, **kw: measured.append(1) or {
        k: {'agreement': 1.0, 'ms': 1.0 if k == 'onnx' else 5.0} for k in runners})
    path = make_tiny_model(tmp_path / 'm.safetensors')
    decision = backends.cache_paths(path, backends.file_sha256(path))['decision']
    for _ in range(2):
        assert FastMap(path, threads=1, backend='auto').backend == 'onnx'
    assert measured == [1] and backends.is_prepared(path, 'auto', 1)
    (entry,) = backends._read_json(decision)['decisions'].values()
    assert entry['cpu_busy'] is True
    busy[0] = False
    assert not backends.is_prepared(path, 'auto', 1)  # the node has a child measure it, not its worker
    for _ in range(2):
        assert FastMap(path, threads=1, backend='auto').backend == 'onnx'
    assert measured == [1, 1] and backends.is_prepared(path, 'auto', 1)
    (entry,) = backends._read_json(decision)['decisions'].values()
    assert entry['cpu_busy'] is False


def test_auto_measurement_is_locked_machine_wide(small, tmp_path, monkeypatch):
    """A second process that measures while the first holds the lock waits, then reads the first
    one's decision: held here, the lock makes another process's flock fail."""
    import subprocess
    import sys
    monkeypatch.setattr(onnx_backend, 'export_onnx', _fake_exporter(small, []))
    monkeypatch.setattr(backends, 'cpu_busy', lambda: False)
    path = make_tiny_model(tmp_path / 'm.safetensors')
    paths = backends.cache_paths(path, backends.file_sha256(path))
    lock = paths['decision'][:-len('.json')] + '.lock'
    probe = ('import fcntl, sys\nf = open(sys.argv[1], "a")\n'
             'try:\n    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)\nexcept OSError:\n    sys.exit(3)\n')
    seen = []

    def measure(runners, **kw):
        seen.append(subprocess.run([sys.executable, '-c', probe, lock]).returncode)
        return {k: {'agreement': 1.0, 'ms': 1.0 if k == 'onnx' else 5.0} for k in runners}
    monkeypatch.setattr(backends, 'measure', measure)
    assert FastMap(path, threads=1, backend='auto').backend == 'onnx'
    assert seen == [3]  # held during the measurement
    assert subprocess.run([sys.executable, '-c', probe, lock]).returncode == 0  # released after it


# /proc/cpuinfo lines of the two kinds of CPU this project runs on (flags shortened)
XEON = ('model name\t: Intel(R) Xeon(R) Platinum 8480+\n'
        'flags\t\t: fpu sse2 avx2 fma avx512f avx512_vnni amx_tile amx_bf16\n')
EPYC = 'model name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 fma f16c pclmulqdq\n'


def test_cpu_key_names_the_model_and_the_kernel_flags():
    assert backends.cpu_key(XEON) == 'Intel(R) Xeon(R) Platinum 8480+|amx_bf16,amx_tile,avx2,avx512_vnni,avx512f,fma'
    assert backends.cpu_key(EPYC) == 'AMD EPYC|avx2,f16c,fma'
    assert backends.cpu_key(EPYC.replace('avx2 ', '')) != backends.cpu_key(EPYC)


def test_choose_takes_the_fastest_that_passes_the_gate():
    results = {'torch': {'agreement': 1.0, 'ms': 10.0}, 'onnx': {'agreement': 1.0, 'ms': 8.0},
               'onnx-int8': {'agreement': 0.97, 'ms': 4.0}}
    assert backends.choose(results) == 'onnx'
    results['onnx-int8']['agreement'] = 0.985
    assert backends.choose(results) == 'onnx-int8'
    results['onnx']['agreement'] = results['onnx-int8']['agreement'] = 0.5
    assert backends.choose(results) == 'torch'


def test_fallback_to_torch_when_export_fails(small, tmp_path, monkeypatch, caplog, gate):
    def broken(*args, **kwargs):
        raise RuntimeError('exporter exploded')
    monkeypatch.setattr(onnx_backend, 'export_onnx', broken)
    path = make_tiny_model(tmp_path / 'm.safetensors')
    models = {}
    for backend in ('onnx', 'onnx-int8', 'auto'):
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger='fastmap_ros'):
            models[backend] = model = FastMap(path, threads=1, backend=backend)
        if backend == 'auto':  # the ORT backends left out, auto times the torch ones: bf16 may win
            assert model.backend in backends.TORCH_BACKENDS  # (it does on a CPU with AVX-512 BF16 or AMX)
        else:
            assert model.backend == 'torch' and model._runner is None, backend
        assert 'exporter exploded' in caplog.text
    # a failed export is retried next time
    assert not any(f.endswith('.json') for f in os.listdir(backends.user_cache_dir()))
    layers, observed, goals = gate
    got = models['onnx'].complete_windows(layers[:1], observed[:1], goals[:1])
    ref = small['torch'].complete_windows(layers[:1], observed[:1], goals[:1])
    assert all(np.allclose(a, b, atol=1e-5) for a, b in zip(got, ref))  # the same weights on torch


def test_fallback_when_onnxruntime_cannot_load(small, tmp_path, monkeypatch, caplog):
    def no_ort(*args, **kwargs):
        raise ImportError('No module named onnxruntime')
    monkeypatch.setattr(onnx_backend, 'export_onnx', _fake_exporter(small, []))
    monkeypatch.setattr(onnx_backend, 'OrtRunner', no_ort)
    path = shutil.copy(small['torch'].path, tmp_path / 'm.safetensors')
    with caplog.at_level(logging.WARNING, logger='fastmap_ros'):
        assert FastMap(str(path), threads=1, backend='onnx').backend == 'torch'
    assert 'onnxruntime' in caplog.text


def test_exports_live_in_the_user_cache_never_beside_the_model(tmp_path, monkeypatch):
    sha = 'ab' * 32
    name = f'x.{sha[:16]}.g{onnx_backend.GRAPH_VERSION}.onnx'
    for var in ('FASTMAP_CACHE', 'ROS_HOME', 'XDG_CACHE_HOME'):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    model = str(tmp_path / 'pkg' / 'x.safetensors')  # as in an installed package
    assert backends.cache_paths(model, sha)['onnx'] == str(tmp_path / 'home' / '.cache' / 'fastmap_ros' / name)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert backends.cache_paths(model, sha)['onnx'] == str(tmp_path / 'xdg' / 'fastmap_ros' / name)
    monkeypatch.setenv('ROS_HOME', str(tmp_path / 'ros'))
    assert backends.cache_paths(model, sha)['onnx'] == str(tmp_path / 'ros' / 'fastmap_ros' / name)
    monkeypatch.setenv('FASTMAP_CACHE', str(tmp_path / 'mine'))
    assert backends.cache_paths(model, sha)['decision'] == str(tmp_path / 'mine' / name.replace('.onnx', '.auto.json'))
    # a cache folder that cannot be written: a folder of this user's in the temporary directory
    monkeypatch.setattr(backends, '_writable', lambda folder: str(folder) != str(tmp_path / 'mine'))
    assert os.path.dirname(backends.cache_paths(model, sha)['onnx']).startswith(tempfile.gettempdir())
    assert not (tmp_path / 'pkg').exists()


def test_backend_argument(tmp_path, monkeypatch):
    path = make_tiny_model(tmp_path / 'm.safetensors')
    with pytest.raises(ValueError, match='backend must be one of'):
        FastMap(path, threads=1, backend='tensorrt')
    monkeypatch.delenv(backends.ENV_BACKEND, raising=False)
    assert FastMap(path, threads=1).backend == 'torch'


def test_background_preparation_starts_on_torch_then_switches(small, tmp_path, caplog):
    """background=True: no waiting for an export at start (torch at once, preparing said); the child
    process makes the cached graph, and the model switches to it, telling on_backend."""
    path = shutil.copy(small['torch'].path, tmp_path / 'm.safetensors')
    switched = threading.Event()
    names = []
    model = FastMap(str(path), threads=1, backend='onnx', background=True,
                    on_backend=lambda name: (names.append(name), switched.set()))
    assert model.backend == 'torch' and model.preparing == 'onnx'
    layers, observed, goals = gate_inputs(2)
    before = model.complete_windows(layers, observed, goals)  # serves maps meanwhile
    assert switched.wait(300), 'background preparation did not finish'
    assert names == ['onnx'] and model.backend == 'onnx' and model.preparing is None
    assert any(f.endswith('.onnx') for f in os.listdir(backends.user_cache_dir()))
    after = model.complete_windows(layers, observed, goals)
    assert _close_share(after[1], before[1], 1e-2) >= 0.99  # onnx now: torch's numbers to rounding
    # the next start finds the graph cached: no background work
    again = FastMap(str(path), threads=1, backend='onnx', background=True)
    assert again.backend == 'onnx' and again.preparing is None


def test_background_preparation_can_be_cancelled(small, tmp_path):
    path = shutil.copy(small['torch'].path, tmp_path / 'm.safetensors')
    model = FastMap(str(path), threads=1, backend='auto', background=True)
    assert model.preparing == 'auto'
    model.cancel_preparation()
    deadline = time.monotonic() + 60
    while model.preparing and time.monotonic() < deadline:
        time.sleep(0.05)
    assert model.preparing is None and model.backend == 'torch'


def test_the_preparing_child_runs_at_low_cpu_priority(tmp_path):
    """backends.prepare's child (the node's background export and auto's timing) lowers its own
    priority before its heavy imports, so a robot stack starting beside it gets the CPU first."""
    from fastmap_ros.runtime import prepare as prepare_module
    path = make_tiny_model(tmp_path / 'm.safetensors')
    nice = []

    def watch(proc):  # the niceness field of /proc/PID/stat, polled while the child runs
        while proc.poll() is None and not nice:
            try:
                with open(f'/proc/{proc.pid}/stat') as f:
                    value = int(f.read().rpartition(')')[2].split()[16])
            except (OSError, ValueError, IndexError):
                break
            if value != os.nice(0):
                nice.append(value)
            time.sleep(0.01)
    assert backends.prepare(path, 'torch', 1, started=watch) == 'torch'
    assert nice == [os.nice(0) + prepare_module.CHILD_NICENESS]
