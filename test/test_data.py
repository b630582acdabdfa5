import numpy as np

from fastmap_ros.training.data import (objmask50_case, patch_mask_to_cells, patch_presence, rotated_window,
                                       sample_window)


def _floor(h=300, w=260, seed=0, noise=True):
    rng = np.random.default_rng(seed)
    f = np.zeros((16, h, w), bool)
    f[0, 20:h - 20, 20:w - 20] = True
    f[3, 100:110, 50:70] = True
    f[0, 100:110, 50:70] = False
    return f | (rng.random((16, h, w)) > 0.999) if noise else f


def test_zero_rotation_is_a_plain_crop():
    f = _floor()
    win = rotated_window(f, 0.0, np.random.default_rng(5))
    # find the offset by matching against every crop position
    hits = [(y, x) for y in range(f.shape[1] - 223) for x in range(f.shape[2] - 223)
            if np.array_equal(f[:, y:y + 224, x:x + 224], win)]
    assert hits


def test_small_map_is_zero_padded():
    f = _floor(150, 120)
    win = rotated_window(f, 0.0, np.random.default_rng(0))
    assert win.shape == (16, 224, 224)
    assert win.sum() == f.sum()  # the whole map fits, nothing lost, the rest is padding


def test_rotation_keeps_cells_up_to_sampling():
    f = _floor(180, 180)
    win = rotated_window(f, 90.0, np.random.default_rng(0))
    assert win[0].sum() == f[0].sum()  # a quarter turn of a map smaller than the window is exact


def test_sample_window_has_floor():
    win = sample_window(_floor(), np.random.default_rng(1))
    assert win[0].mean() >= 0.10


def test_objmask50_case_contract():
    rng = np.random.default_rng(2)
    case = objmask50_case([_floor(noise=False)], rng)
    assert case.goal == 3
    masked = ~case.observed
    assert masked.sum() == 98 * 256
    assert not (case.truth[case.goal] & case.observed).any()  # every goal cell is hidden
    assert not case.layers[:, masked].any()  # masked cells are zero in every layer


def test_patch_helpers():
    win = np.zeros((16, 224, 224), bool)
    win[5, 20, 40] = True
    p = patch_presence(win)
    assert p.shape == (196, 16) and p[1 * 14 + 2, 5] and p.sum() == 1
    m = np.zeros(196, bool)
    m[15] = True
    cells = patch_mask_to_cells(m)
    assert cells.sum() == 256 and cells[16:32, 16:32].all()
