import subprocess
import sys

import numpy as np

from model_fixtures import make_tiny_model


def _write_input(path, n=3):
    rng = np.random.default_rng(0)
    layers = (rng.random((n, 16, 224, 224)) > 0.95).astype(np.uint8)
    observed = np.ones((n, 224, 224), bool)
    observed[:, :112] = False
    layers[:, :, ~observed[0]] = 0
    np.savez(path, layers=layers, observed=observed, goal=np.array([2, -1, 15][:n], np.int16),
             layer_names=np.array(['x'] * 16), resolution=np.float64(0.05))
    return layers, observed


def _run(args):
    return subprocess.run([sys.executable, '-m', 'fastmap_ros', 'predict'] + args,
                          capture_output=True, text=True, timeout=300)


def test_predict_cli_contract(tmp_path):
    layers, observed = _write_input(tmp_path / 'x.npz')
    model = make_tiny_model(tmp_path / 'tiny.safetensors')
    r = _run(['--input', str(tmp_path / 'x.npz'), '--output', str(tmp_path / 'y.npz'), '--model', model,
              '--threads', '1'])
    assert r.returncode == 0, r.stderr
    with np.load(tmp_path / 'y.npz') as y:
        probs, gl = y['layers'], y['goal_likelihood']
    assert probs.shape == (3, 16, 224, 224) and probs.dtype in (np.float16, np.float32)
    assert gl.shape == (3, 224, 224) and gl.dtype == np.float32
    assert 0 <= probs.min() and probs.max() <= 1 and 0 <= gl.min() and gl.max() <= 1
    assert np.array_equal(probs[:, :, observed[0]].astype(np.uint8), layers[:, :, observed[0]])
    assert not gl[1].any()  # goal -1: no goal, no likelihood


def test_predict_cli_on_shipped_default_and_unconditional(tmp_path):
    _write_input(tmp_path / 'x.npz', n=1)
    r = _run(['--input', str(tmp_path / 'x.npz'), '--output', str(tmp_path / 'y.npz'), '--unconditional',
              '--threads', '1'])
    assert r.returncode == 0, r.stderr
    assert np.load(tmp_path / 'y.npz')['layers'].shape == (1, 16, 224, 224)


def test_predict_cli_rejects_bad_input(tmp_path):
    np.savez(tmp_path / 'bad.npz', layers=np.zeros((1, 3, 10, 10), np.uint8),
             observed=np.zeros((1, 10, 10), bool), goal=np.zeros(1, np.int16))
    r = _run(['--input', str(tmp_path / 'bad.npz'), '--output', str(tmp_path / 'y.npz')])
    assert r.returncode != 0 and 'expected (N, 16, 224, 224)' in r.stderr
