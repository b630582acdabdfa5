"""A tiny, randomly initialised FastMap saved to a temporary file, for tests of the model code."""
import torch

from fastmap_ros.model.checkpoint import build_tokenizer, build_transformer, save_model
from fastmap_ros.model.config import DEFAULTS, _merge

TINY = _merge(DEFAULTS, {'name': 'tiny-test', 'tokenizer': {'num_bits': 9, 'enc_width': 16, 'dec_width': 16},
                         'transformer': {'dim': 32, 'depth': 1, 'heads': 2}})


def make_tiny_model(path, seed=0):
    torch.manual_seed(seed)
    tok, tr = build_tokenizer(TINY), build_transformer(TINY)
    save_model(str(path), TINY, tok, tr, {'variant': 'test'})
    return str(path)
