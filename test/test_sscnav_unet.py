"""The SSCNav-style U-Net of eval's comparison row: shapes, observed cells pasted back, its goal
likelihood, a model file round trip, and that a few training steps on a tiny batch lower the loss."""
import numpy as np
import torch

from fastmap_ros.model.context_decoder import masked_loss
from fastmap_ros.model.sscnav_unet import load_unet, save_unet, SSCNavUNet

SMALL = {'widths': [8, 16, 32], 'blocks': 1, 'mid_blocks': 1}


def _case(seed=0, size=64):
    rng = np.random.default_rng(seed)
    truth = rng.random((16, size, size)) < 0.2
    observed = np.ones((size, size), bool)
    observed[16:48, 16:48] = False
    return truth, observed


def test_output_is_per_layer_logits_at_full_resolution():
    module = SSCNavUNet(**SMALL)
    out = module(torch.rand(2, 16, 64, 96), torch.rand(2, 64, 96) > 0.5)
    assert out.shape == (2, 16, 64, 96)
    assert 0.5e6 < SSCNavUNet().num_params < 2e6  # the default's size, as the issue asks


def test_complete_pastes_observed_cells_back_and_reads_the_goal_layer():
    torch.manual_seed(0)
    truth, observed = _case()
    layers = (truth & observed).astype(np.float32)
    probs, likelihood = SSCNavUNet(**SMALL).eval().complete(layers, observed, goal=4)
    assert probs.shape == truth.shape and probs.dtype == np.float32
    assert np.array_equal(probs[:, observed], layers[:, observed])
    assert ((probs[:, ~observed] > 0) & (probs[:, ~observed] < 1)).all()  # the network's own guess
    assert np.array_equal(likelihood, probs[4])


def test_model_file_round_trip(tmp_path):
    torch.manual_seed(1)
    module = SSCNavUNet(**SMALL).eval()
    save_unet(str(tmp_path / 'u.safetensors'), module, SMALL, {'step': 3})
    loaded, info = load_unet(str(tmp_path / 'u.safetensors'))
    x, obs = torch.rand(1, 16, 32, 32), torch.rand(1, 32, 32) > 0.5
    assert info == {'step': 3} and torch.equal(module(x, obs), loaded(x, obs))


def test_a_few_training_steps_lower_the_masked_loss():
    torch.manual_seed(2)
    truth = torch.from_numpy(np.stack([_case(s, 32)[0] for s in range(4)])).float()
    observed = torch.from_numpy(np.stack([_case(s, 32)[1] for s in range(4)]))
    goals = torch.tensor([1, 5, -1, 9])
    module = SSCNavUNet(**SMALL)
    opt = torch.optim.AdamW(module.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss = masked_loss(module(truth * observed.unsqueeze(1), observed), truth, ~observed, goals)[0]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0] - 0.05, losses
