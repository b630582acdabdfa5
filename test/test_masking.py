import numpy as np
from scipy import ndimage

from fastmap_ros.training.masking import draw_goal, make_explore_mask, make_mask, mask_ratio, pick_goal


def test_schedule_two_phases():
    rng = np.random.default_rng(0)
    total = 1000
    warm = [mask_ratio(s, total, rng) for s in range(250)]
    assert min(warm) >= 0.15 and max(warm) <= 0.20
    later = [mask_ratio(s, total, rng) for s in range(250, total)]
    assert abs(later[0] - 0.15) < 1e-6 and abs(later[-1] - 0.75) < 1e-6
    assert all(b >= a - 1e-12 for a, b in zip(later, later[1:]))  # cosine ramp rises monotonically
    mid = mask_ratio(250 + (total - 250 - 1) // 2, total, rng)
    assert 0.40 < mid < 0.50


def test_object_aware_mask_covers_goal_and_hits_ratio():
    rng = np.random.default_rng(1)
    presence = np.zeros((196, 16), bool)
    presence[[3, 50, 51, 190], 4] = True
    mask = make_mask(presence, 0.5, 4, rng)
    assert mask.sum() == 98
    assert mask[[3, 50, 51, 190]].all()


def test_goal_larger_than_ratio_masks_all_its_patches():
    presence = np.zeros((196, 16), bool)
    presence[:150, 2] = True
    mask = make_mask(presence, 0.5, 2, np.random.default_rng(2))
    assert mask[:150].all() and mask.sum() == 150


def test_random_mask_without_goal():
    mask = make_mask(np.zeros((196, 16), bool), 0.25, -1, np.random.default_rng(3))
    assert mask.sum() == 49


def test_pick_goal_needs_four_cells():
    rng = np.random.default_rng(4)
    counts = np.zeros(16, int)
    counts[0] = 1000
    assert pick_goal(counts, rng) == -1
    counts[5] = 3
    assert pick_goal(counts, rng) == -1
    counts[7] = 4
    assert {pick_goal(counts, rng) for _ in range(20)} == {7}


def test_draw_goal_chooses_unconditional_object_aware_or_random_masks():
    counts = np.array([500, 0, 10, 0, 7] + [0] * 11)
    rng = np.random.default_rng(0)
    assert draw_goal(counts, rng, p_object=1.0, p_uncond=1.0) == (-1, -1)
    for _ in range(20):
        goal, mask_goal = draw_goal(counts, rng, p_object=1.0, p_uncond=0.0)
        assert goal in (2, 4) and mask_goal == goal
        goal, mask_goal = draw_goal(counts, rng, p_object=0.0, p_uncond=0.0)
        assert goal in (2, 4) and mask_goal == -1


def test_explore_mask_is_one_seen_blob_of_floor_and_hides_the_goal():
    rng = np.random.default_rng(0)
    side = 14
    presence = np.zeros((side * side, 16), dtype=bool)
    grid = np.zeros((side, side), dtype=bool)
    grid[2:12, 1:13] = True  # floor patches; the rest of the window holds nothing
    presence[:, 0] = grid.reshape(-1)
    presence[side * 5 + 6, 3] = presence[side * 5 + 7, 3] = True  # the goal (layer 3) in two floor patches
    sizes = []
    for _ in range(50):
        mask = make_explore_mask(presence, 3, rng)
        seen = ~mask
        goal = presence[:, 3].reshape(side, side)
        near_goal = ndimage.binary_dilation(goal, np.ones((3, 3), bool), 2).reshape(-1)
        assert not seen[near_goal].any()  # the goal is never observed, nor anything within 2 patches of it
        seen_floor = (seen & presence[:, 0]).reshape(side, side)
        labels, count = ndimage.label(seen_floor)  # 4-connected
        assert count == 1
        # what is seen beyond the floor blob borders it (walls and objects in view)
        ring = ndimage.binary_dilation(seen_floor) & ~seen_floor
        assert not (seen.reshape(side, side) & ~seen_floor & ~ring).any()
        sizes.append(int(seen_floor.sum()))
    assert min(sizes) < 10 < max(sizes)  # drawn towards small blobs, some large
    assert np.median(sizes) < 0.5 * grid.sum()
    assert make_explore_mask(np.zeros((side * side, 16), dtype=bool), -1, rng).all()  # no floor: all masked
