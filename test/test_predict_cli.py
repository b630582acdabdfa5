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


def test_eval_cli_table_with_baselines_and_ceiling(tmp_path):
    """`eval` on a small generated maps file: one table with FastMap, both baselines, the SSCNav
    U-Net and the true-token ceiling; observed-only scores 0 on masked cells, and the ceiling row
    uses the truth."""
    from fastmap_ros.model.sscnav_unet import save_unet, SSCNavUNet
    from fastmap_ros.worlds.synthetic_maps import synthetic_house
    floors = {f'house_{k}': synthetic_house(k, 300, 300)[0].astype(bool) for k in range(2)}
    np.savez(tmp_path / 'maps.npz', **floors)
    model = make_tiny_model(tmp_path / 'tiny.safetensors')
    other = make_tiny_model(tmp_path / 'other.safetensors', seed=1)  # other weights: other scores
    unet_cfg = {'widths': [8, 16, 32], 'blocks': 1, 'mid_blocks': 1}
    save_unet(str(tmp_path / 'unet.safetensors'), SSCNavUNet(**unet_cfg), unet_cfg)

    def evaluate(*args):
        r = subprocess.run([sys.executable, '-m', 'fastmap_ros', 'eval', '--maps', str(tmp_path / 'maps.npz'),
                            '--floors', 'all', '--cases', '4', '--ablation-model', '', *args,
                            '--threads', '1', '--backend', 'torch', '--json', str(tmp_path / 'rows.json')],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        import json
        return r, json.load(open(tmp_path / 'rows.json'))
    r, rows = evaluate('--model', model, '--vqvae-model', other, '--sscnav-model', str(tmp_path / 'unet.safetensors'))
    assert set(rows) == {'FastMap', 'FastMap-VQVAE', 'SSCNav (CNN)', 'nearest-observed fill', 'observed-only',
                         '(ceiling: true tokens)'}
    # the VQ-VAE row is the --vqvae-model file's: the same scores as that file as the main model
    _, alone = evaluate('--model', other, '--vqvae-model', '', '--sscnav-model', '')
    assert 'FastMap-VQVAE' not in alone and 'SSCNav (CNN)' not in alone

    def scores(row):
        return {k: v for k, v in row.items() if k not in ('size', 'ms_per_map')}
    assert scores(rows['FastMap-VQVAE']) == scores(alone['FastMap'])
    assert scores(rows['FastMap-VQVAE']) != scores(rows['FastMap'])
    assert rows['observed-only']['mIoU_masked'] == 0.0
    assert all(rows[k]['cases'] == 4 for k in rows)
    for name in rows:
        assert f'| {name} |' in r.stdout
