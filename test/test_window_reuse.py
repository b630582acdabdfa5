"""A map that grows a little at a time: only the windows whose input changed are recomputed, and
the result equals a full recompute exactly (window reuse runs one window per model call, so a
fresh completer with reuse on computes every window the same way), and a batched recompute to
float rounding (kernels are chosen by batch size)."""
import numpy as np
import pytest

from fastmap_ros.completion.completer import MapCompleter
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from fastmap_ros.runtime.inference import FastMap
from model_fixtures import make_tiny_model
from msg_adapters import GridInfo

ORIGIN = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@pytest.fixture(scope='module')
def tiny(tmp_path_factory):
    return FastMap(make_tiny_model(tmp_path_factory.mktemp('m') / 'tiny.safetensors'), threads=1,
                   backend='torch')


def grow(labels, masks):
    """Partial maps where each differs from the one before in one corner only."""
    out = [partial_labels(labels, masks[0])]
    h, w = labels.shape
    for k, m in enumerate(masks[1:4]):
        grid = out[-1].copy()
        ys, xs = [slice(0, h // 3), slice(2 * h // 3, h)][k % 2], [slice(0, w // 3), slice(2 * w // 3, w)][k // 2]
        grid[ys, xs] = partial_labels(labels, m)[ys, xs]
        out.append(grid)
    return out


def test_reused_windows_equal_a_full_recompute(tiny):
    _, labels, masks = explore_sequence(4, 520, 520)
    maps = grow(labels, masks)
    streaming = MapCompleter(tiny, reuse_windows=True)
    for i, grid in enumerate(maps):
        info = GridInfo(520, 520, 0.05, ORIGIN, 'map', (i, 0))
        got = streaming.complete_labels(grid, info, (2,))
        fresh = MapCompleter(tiny, reuse_windows=True)
        want = fresh.complete_labels(grid, info, (2,))
        assert fresh.window_cache.reused == 0
        np.testing.assert_array_equal(got.labels, want.labels)
        np.testing.assert_array_equal(got.goal_percent, want.goal_percent)
        batched = MapCompleter(tiny, reuse_windows=False).complete_labels(grid, info, (2,))
        assert np.mean(got.labels != batched.labels) < 1e-3
        assert np.abs(got.goal_percent.astype(int) - batched.goal_percent).max() <= 1
        cache = streaming.window_cache
        if i == 0:
            assert cache.reused == 0 and cache.computed == 9
        elif not np.array_equal(grid, maps[i - 1]):
            assert 0 < cache.reused < 9, (cache.reused, cache.computed)  # a corner changed, not all


def test_any_change_of_goal_or_settings_recomputes_every_window(tiny):
    _, labels, masks = explore_sequence(5, 300, 300)
    grid = partial_labels(labels, masks[2])
    info = GridInfo(300, 300, 0.05, ORIGIN, 'map', (0, 0))
    c = MapCompleter(tiny, reuse_windows=True)
    c.complete_labels(grid, info, (2,))
    c.complete_labels(grid, info, (2,))
    assert c.window_cache.computed == 0 and c.window_cache.reused == 4
    c.complete_labels(grid, info, (3,))  # another goal
    assert c.window_cache.reused == 0
    c.overlap = 0.75  # other windows (3 x 3 instead of 2 x 2)
    c.complete_labels(grid, info, (3,))
    assert c.window_cache.reused == 0
    tiny.decode, before = 'expected', tiny.decode  # another decoding
    try:
        c.complete_labels(grid, info, (3,))
        assert c.window_cache.reused == 0
    finally:
        tiny.decode = before
