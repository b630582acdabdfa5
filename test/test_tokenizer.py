import torch

from fastmap_ros.model.tokenizer import (BitVAE, binarize, bits_to_index, code_entropy_loss, index_to_bits,
                                         map_to_patches, patches_to_map, reconstruction_loss)


def test_index_bits_round_trip_all_codes():
    index = torch.arange(512)
    bits = index_to_bits(index, 9)
    assert bits.shape == (512, 9)
    assert set(bits.unique().tolist()) == {-1.0, 1.0}
    assert torch.equal(bits_to_index(bits), index)


def test_bit_weights():
    bits = torch.tensor([[1., -1, -1], [-1, 1, -1], [1, 1, 1]])
    assert bits_to_index(bits).tolist() == [1, 2, 7]


def test_binarize_is_sign_with_straight_through_gradient():
    x = torch.tensor([-2.0, -0.0, 0.3, 5.0], requires_grad=True)
    y = binarize(x)
    assert y.tolist() == [-1.0, -1.0, 1.0, 1.0]
    y.sum().backward()
    assert x.grad.tolist() == [1.0, 1.0, 1.0, 1.0]


def test_shapes_and_tokens():
    model = BitVAE(9, 16, 16)
    maps = (torch.rand(2, 16, 224, 224) > 0.8).float()
    tokens = model.encode(maps)
    assert tokens.shape == (2, 196)
    assert tokens.min() >= 0 and tokens.max() < 512
    assert model(maps).shape == (2, 16, 224, 224)


def test_encoder_and_decoder_are_patch_local():
    torch.manual_seed(0)
    model = BitVAE(9, 16, 16).eval()
    maps = (torch.rand(1, 16, 224, 224) > 0.7).float()
    changed = maps.clone()
    changed[:, :, :16, :16] = 1 - changed[:, :, :16, :16]  # only patch 0
    a, b = model.encode(maps), model.encode(changed)
    assert torch.equal(a[:, 1:], b[:, 1:])
    ra, rb = model(maps), model(changed)
    assert torch.equal(ra[..., 16:, :], rb[..., 16:, :]) and torch.equal(ra[..., :, 16:], rb[..., :, 16:])


def test_patch_table_is_the_decoder():
    torch.manual_seed(1)
    model = BitVAE(9, 16, 16).eval()
    maps = (torch.rand(1, 16, 224, 224) > 0.7).float()
    table = model.patch_table()
    assert table.shape == (512, 16, 16, 16)
    tokens = model.encode(maps)[0]
    via_table = patches_to_map(table[tokens].view(1, 14, 14, 16, 16, 16))
    assert torch.allclose(via_table, torch.sigmoid(model(maps)), atol=1e-6)


def test_patch_reshape_round_trip():
    x = torch.randn(2, 16, 224, 224)
    p = map_to_patches(x)
    assert p.shape == (2, 14, 14, 16, 16, 16)
    assert torch.equal(p[1, 3, 5], x[1, :, 48:64, 80:96])
    assert torch.equal(patches_to_map(p), x)


def test_reconstruction_loss_perfect_and_wrong():
    target = torch.zeros(4, 16, 16, 16)
    target[:, 0, :8] = 1
    good = (target * 2 - 1) * 20
    total, bce, iou = reconstruction_loss(good, target)
    assert bce < 1e-6 and iou < 1e-6
    total_bad, _, iou_bad = reconstruction_loss(-good, target)
    assert iou_bad > 0.99 and total_bad > total


def test_code_entropy_prefers_spread_codes():
    spread = index_to_bits(torch.arange(512), 9) * 3
    collapsed = torch.ones(512, 9) * 3
    assert code_entropy_loss(spread) < code_entropy_loss(collapsed)
