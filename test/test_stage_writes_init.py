"""Every training stage that starts from --init writes that model back with only its own part
replaced (training/train.py write_init_with): a stage that dropped the house completion or the goal
prior would ship a model without them."""
import pytest
import torch
from safetensors import safe_open

from fastmap_ros.model.checkpoint import DEFAULT_MODEL, load_model, load_house_completion
from fastmap_ros.training.train import write_init_with


def test_one_part_replaced_the_others_kept(tmp_path):
    cfg = load_model(DEFAULT_MODEL)[0]
    house = load_house_completion(DEFAULT_MODEL, cfg)
    with torch.no_grad():
        for p in house.parameters():
            p.add_(1.0)
    out = str(tmp_path / 'model.safetensors')
    write_init_with(DEFAULT_MODEL, out, {'house_from': 'test'}, {}, house=house)
    with safe_open(DEFAULT_MODEL, 'pt') as a, safe_open(out, 'pt') as b:
        assert set(a.keys()) == set(b.keys())
        for k in a.keys():
            same = a.get_tensor(k).equal(b.get_tensor(k))
            assert same != k.startswith('house.'), k
    assert load_model(out)[3]['house_from'] == 'test'


def test_an_unknown_part_is_refused(tmp_path):
    with pytest.raises(ValueError, match='parts'):
        write_init_with(DEFAULT_MODEL, str(tmp_path / 'm.safetensors'), {}, {}, tokenizer=None)
