"""The home generator (fastmap_ros.worlds.homes), its exploration, and the demo's picture."""
import os

import numpy as np
import pytest
from scipy import ndimage

from fastmap_ros.worlds.homes import (explore_home, free_space_of_layers, free_space_of_rooms, goal_to_find,
                                      synthetic_home, visible)
from fastmap_ros.model.layers import LAYER_NAMES

SEEDS = range(6)


@pytest.fixture(scope='module', params=SEEDS)
def home(request):
    return request.param, *synthetic_home(request.param, 224, 288)


def test_objects_never_on_floor_and_every_room_furnished(home):
    _, layers, rooms = home
    assert layers.shape == (16, 224, 288) and layers.dtype == bool
    assert not (layers[0] & layers[1:].any(0)).any()
    assert 4 <= len(rooms) <= 9
    kinds = {r.kind for r in rooms}
    assert {'living room', 'bathroom'} <= kinds and kinds <= {'living room', 'kitchen', 'bedroom', 'bathroom'}
    for room in rooms:
        assert room.objects, f'{room.kind} has no furniture'
    speckle = ndimage.binary_closing(layers[0]) & ~layers[0]
    assert 0.02 < speckle.sum() / layers[0].sum() < 0.15  # single-cell holes, as in Gibson


def test_walls_separate_rooms_and_doorways_connect_them(home):
    _, layers, rooms = home
    free = free_space_of_rooms(rooms, layers.shape[1:])
    doors = np.zeros_like(free)
    for room in rooms:
        for y0, x0, y1, x1 in room.doors:
            doors[y0:y1, x0:x1] = True
    _, parts = ndimage.label(free & ~doors)
    assert parts == len(rooms)  # without the doorways every room is closed by walls
    _, parts = ndimage.label(free)
    assert parts == 1  # through them all rooms are one
    assert not (layers.any(0) & ~free).any()  # walls and outside carry no layer
    floor, _ = ndimage.label(ndimage.binary_closing(layers[0], iterations=2) & free)
    sizes = np.bincount(floor.ravel())[1:]
    assert sizes.max() > 0.99 * sizes.sum()  # the floor runs through the doorways (but for specks)


def test_generator_and_exploration_are_deterministic():
    runs = [synthetic_home(seed, 224, 288) for seed in (11, 11, 12)]
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert not np.array_equal(runs[0][0], runs[2][0])
    (m1, p1), (m2, p2) = (explore_home(runs[k][0], runs[k][1], seed=11, steps=4) for k in (0, 1))
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(np.stack(m1), np.stack(m2))


def test_exploration_grows_along_the_path_and_walls_block_sight(home):
    seed, layers, rooms = home
    masks, path = explore_home(layers, rooms, seed=seed, steps=4)
    assert len(masks) == 4
    for before, after in zip(masks[:-1], masks[1:]):
        assert (after >= before).all() and after.sum() > before.sum()
    free = free_space_of_rooms(rooms, layers.shape[1:])
    assert free[path[:, 0], path[:, 1]].all()
    assert 0.4 < masks[-1][free].mean() < 0.9  # part of the home stays to be completed
    steps = np.abs(np.diff(path, axis=0)).max(1)
    assert (steps <= 1).all()  # a connected walk
    assert goal_to_find(layers, masks[-1]) in LAYER_NAMES[1:]


def test_visible_stops_at_walls():
    free = np.ones((40, 40), bool)
    free[:, 20] = False  # a wall
    seen = visible(free, 20, 10, 25)
    assert seen[20, 20] and seen[20, 0] and not seen[:, 21:].any()


def test_exploration_of_a_map_without_rooms():
    layers, _ = synthetic_home(2, 224, 288)
    masks, path = explore_home(layers, None, seed=0, steps=3)
    assert len(masks) == 3 and len(path) > 10 and masks[-1].any()
    assert free_space_of_layers(layers)[path[:, 0], path[:, 1]].all()


def test_demo_draws_four_panels_from_the_bundled_bag(tmp_path):
    pytest.importorskip('rclpy')
    from PIL import Image
    from fastmap_ros.tools import demo
    import torch
    from node_process import fresh_domain
    out = tmp_path / 'demo.png'
    before = (dict(os.environ), torch.get_num_threads())
    domain = fresh_domain()
    assert demo.main(['--output', str(out), '--domain-id', domain, '--threads', '2']) == 0
    assert (dict(os.environ), torch.get_num_threads()) == before  # nothing of the caller's changed
    img = np.asarray(Image.open(out).convert('RGB'))
    rows, truth, route = demo.bag_inputs(demo.default_bag())
    assert truth is not None and route is not None and len(route) > 10
    h, w = truth.shape
    panel_w = round(w * 440 / max(h, w))
    assert img.shape[1] >= 4 * panel_w
    # four panels: each column band has map colours (not the white background) in it
    band = img[40:40 + round(h * 440 / max(h, w))]
    for k in range(4):
        x = 12 + k * (panel_w + 12)
        part = band[:, x + 5:x + panel_w - 5]
        assert (part != 255).any(-1).mean() > 0.3, f'panel {k + 1} is empty'


def test_demo_draws_a_floor_of_a_map_archive(tmp_path, capsys):
    """demo --floor NPZ NAME: a floor of a 16-layer archive (the format of Gibson's train_maps.npz; a
    generated home here) is explored, replayed into the node and drawn; a name the archive lacks is
    refused with the names it has."""
    pytest.importorskip('rclpy')
    from PIL import Image
    from fastmap_ros.tools import demo
    from node_process import fresh_domain
    layers, _ = synthetic_home(5, 224, 288)
    npz = tmp_path / 'maps.npz'
    np.savez_compressed(npz, home_5=layers.astype(np.uint8))
    out = tmp_path / 'floor.png'
    assert demo.main(['--floor', str(npz), 'home_5', '--output', str(out), '--domain-id', fresh_domain(),
                      '--threads', '1', '--backend', 'torch']) == 0
    assert f'home_5 of {npz}' in capsys.readouterr().out
    assert np.asarray(Image.open(out).convert('RGB')).shape[1] > 4 * 100
    with pytest.raises(SystemExit, match='has no floor .Merom_0. .it has home_5.'):
        demo.floor_inputs(str(npz), 'Merom_0')
