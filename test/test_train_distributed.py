"""train under torchrun: 2 CPU processes (gloo) take the same steps as one process over the same
global batches, so the transformers they write match (float tolerance)."""
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from fastmap_ros.model.checkpoint import load_model
from test_train_cli import _write_floors
from fastmap_ros.training.train import main as train_main


def _transformer(path):
    return {k: v.clone() for k, v in load_model(str(path))[2].state_dict().items()}


def test_two_ranks_match_one_process(tmp_path):
    _write_floors(tmp_path)
    # a learning rate high enough that 4 warm-up steps move the weights well beyond the tolerance
    config = (tmp_path / 'tiny.yaml').read_text().replace('dataset_windows: 16}', 'dataset_windows: 16, lr: 1.0}')
    (tmp_path / 'tiny.yaml').write_text(config)
    common = ['--config', str(tmp_path / 'tiny.yaml'), '--maps', str(tmp_path / 'maps.npz'), '--threads', '1']
    # one tokenizer and token dataset for both runs: only the transformer stage runs data-parallel
    train_main(common + ['--run-dir', str(tmp_path / 'one'), '--stage', 'tokenizer'])
    (tmp_path / 'two').mkdir()
    shutil.copy(tmp_path / 'one' / 'tokenizer_state.pt', tmp_path / 'two')
    train_main(common + ['--run-dir', str(tmp_path / 'one'), '--stage', 'transformer'])
    shutil.copy(tmp_path / 'one' / 'tokens_train.npz', tmp_path / 'two')
    shutil.copy(tmp_path / 'one' / 'tokens_val.npz', tmp_path / 'two')
    torchrun = Path(sys.executable).parent / 'torchrun'
    r = subprocess.run([str(torchrun), '--standalone', '--nproc_per_node', '2', '-m', 'fastmap_ros', 'train',
                        *common, '--run-dir', str(tmp_path / 'two'), '--stage', 'transformer'],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    one = _transformer(tmp_path / 'one' / 'fastmap_objmask.safetensors')
    two = _transformer(tmp_path / 'two' / 'fastmap_objmask.safetensors')
    start = _transformer_init(tmp_path)
    moved = max(float((one[k] - start[k]).abs().max()) for k in one)
    assert moved > 1e-2, 'training changed the weights'
    # the key bias gets no gradient but rounding noise (a constant per query row does not change the
    # attention softmax), which Adam scales up to full steps: it is left out, all else must match
    for k in one:
        if k.endswith('qkv.bias'):
            n = len(one[k]) // 3
            one[k], two[k] = torch.cat([one[k][:n], one[k][2 * n:]]), torch.cat([two[k][:n], two[k][2 * n:]])
        torch.testing.assert_close(two[k], one[k], rtol=1e-4, atol=1e-6, msg=k)
    # rank 0 alone wrote the log: one line per checkpoint
    assert (tmp_path / 'two' / 'train_log.jsonl').read_text().count('transformer_objmask') == 2


def _transformer_init(tmp_path):
    """The transformer both runs started from (the config's seed)."""
    from fastmap_ros.model.checkpoint import build_transformer
    from fastmap_ros.model.config import load_config
    torch.manual_seed(load_config(str(tmp_path / 'tiny.yaml'))['train']['seed'])
    return build_transformer(load_config(str(tmp_path / 'tiny.yaml'))).state_dict()
