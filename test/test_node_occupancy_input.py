"""The installed `completer` fed as a robot's stack feeds it (input_format:=occupancy), as a child
process: slam_toolbox's latched occupancy grid on `map`, published before the node starts, and a
segmenter's category grids for 4 of the 15 categories at 10 cm with an origin of their own; and
the errors a user meets wiring it (a 0/100 grid on the label topic, a layer in another frame), each
naming the topic and the field."""
import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid

from fastmap_ros.completion.topics import layer_topic_name
from fastmap_ros.model.layers import LAYER_NAMES
from fastmap_ros.worlds.synthetic_maps import explore_sequence, partial_labels
from msg_adapters import fill_grid, grid_info, grid_values, GridInfo
from node_process import Client, fresh_domain, start_completer, stamp_of
from test_node_process import label_grid

CATEGORIES = ('chair', 'couch', 'bed', 'toilet')  # what a small segmenter has
COARSE = 0.10  # the segmenter's grid, m per cell (the map's: 5 cm)
SHIFT_M = (-0.4, -0.6)  # its origin, against the map's (0, 0)


def layer_topic(name: str) -> str:
    return f'fastmap/semantic_map/{layer_topic_name(name)}'


@pytest.fixture(scope='module')
def scene():
    """(partial label grid, truth labels) of a half-explored synthetic home, 224 x 224 at 5 cm."""
    _, labels, masks = explore_sequence(21, 224, 224)
    return partial_labels(labels, masks[3]), labels


def occupancy_of(labels):
    """slam_toolbox's view of a label grid: floor free (0), walls and furniture occupied (100)."""
    return np.where(labels < 0, -1, np.where(labels == 1, 0, 100)).astype(np.int8)


def category_grid(labels, layer: int, stamp):
    """A segmenter's percent grid of one layer at COARSE m, origin SHIFT_M: 100 where any 5 cm cell
    under a coarse cell is the layer, 0 where the cells under it were seen and are not, else -1."""
    pad = (int(round(-SHIFT_M[1] / 0.05)), int(round(-SHIFT_M[0] / 0.05)))  # rows, cols before the map
    h, w = labels.shape[0] + pad[0] + 2, labels.shape[1] + pad[1] + 2
    h, w = h + h % 2, w + w % 2
    fine = np.full((h, w), -1, np.int8)
    fine[pad[0]:pad[0] + labels.shape[0], pad[1]:pad[1] + labels.shape[1]] = labels
    blocks = fine.reshape(h // 2, 2, w // 2, 2).transpose(0, 2, 1, 3).reshape(h // 2, w // 2, 4)
    value = np.where((blocks == 1 + layer).any(-1), 100, np.where((blocks >= 0).any(-1), 0, -1))
    info = GridInfo(w // 2, h // 2, COARSE, (SHIFT_M[0], SHIFT_M[1], 0.0, 0.0, 0.0, 0.0, 1.0), 'map', stamp)
    return fill_grid(OccupancyGrid(), info, value.astype(np.int8))


def test_slam_grid_and_four_category_layers_at_another_resolution_are_completed(tmp_path, scene):
    partial, _ = scene
    domain = fresh_domain()
    topics = [layer_topic(name) for name in CATEGORIES]
    client = Client(domain, input_topic='map', layer_inputs=topics, outputs=('completed_map',))
    proc = None
    try:
        grid = label_grid(occupancy_of(partial), (50, 0))
        client.maps.publish(grid)  # latched, before the node is there (slam_toolbox's /map)
        proc = start_completer(tmp_path, 'input_format:=occupancy', 'threads:=1', 'backend:=torch',
                               domain=domain)
        assert 'occupancy on ' in proc.output and 'transient_local' in proc.output, proc.output
        out = client.inbox['completed_map'].wait(lambda m: stamp_of(m) == (50, 0))
        assert grid_info(out) == grid_info(grid)
        first = grid_values(out)
        seen = partial >= 0
        # the geometry alone: floor where free, no layer where occupied, every unseen cell completed
        np.testing.assert_array_equal(first[seen], np.where(partial[seen] == 1, 1, 0))
        assert (first >= 0).all()
        # the segmenter's layers come in: each new one completes the latest /map with them
        mark = client.inbox['completed_map'].mark()
        layers = {t: category_grid(partial, LAYER_NAMES.index(name), (51, 0)) for t, name in zip(topics, CATEGORIES)}
        for topic, msg in layers.items():
            client.wait_connected(client.layer_pubs[topic])
            client.layer_pubs[topic].publish(msg)
        wanted = [1 + LAYER_NAMES.index(name) for name in CATEGORIES]
        coarse = {}
        for name in CATEGORIES:  # where the 10 cm grid says the layer is present, on the map's cells
            index = LAYER_NAMES.index(name)
            values = category_grid(partial, index, (51, 0))
            v = grid_values(values)
            rows = ((np.arange(224) + 0.5) * 0.05 - SHIFT_M[1]) // COARSE
            cols = ((np.arange(224) + 0.5) * 0.05 - SHIFT_M[0]) // COARSE
            coarse[index] = v[rows.astype(int)][:, cols.astype(int)] == 100

        coarse = {i: m for i, m in coarse.items() if m.any()}  # the layers this part of the home has
        assert len(coarse) >= 3

        def has_all(msg):
            labels = grid_values(msg)
            return all((labels[coarse[i]] == 1 + i).any() for i in coarse)
        out = client.inbox['completed_map'].wait(has_all, mark)
        assert stamp_of(out) == (50, 0)  # the map's stamp and geometry: the layers are resampled into it
        labels = grid_values(out)
        present = np.any([coarse[i] for i in coarse], axis=0)
        # a cell a layer claims carries one of the claimed layers (the rarer wins a shared cell)
        assert np.isin(labels[present], wanted).all()
        # the rest of the seen cells: as the occupancy grid says
        rest = seen & ~present
        np.testing.assert_array_equal(labels[rest], np.where(partial[rest] == 1, 1, 0))
        # the categories the segmenter lacks are not observed: nothing of theirs is pasted back as seen
        for label in set(np.unique(partial[seen])) - set(wanted) - {0, 1}:
            assert not ((labels == label) & seen & (partial == label)).any()
        assert (labels >= 0).all()
    finally:
        client.close()
        if proc is not None:
            proc.kill()


def test_input_errors_name_the_topic_the_field_and_the_input_to_use(tmp_path, scene):
    partial, _ = scene
    domain = fresh_domain()
    client = Client(domain, layer_inputs=[layer_topic('chair')], outputs=('completed_map',))
    proc = start_completer(tmp_path, 'threads:=1', 'backend:=torch', domain=domain)
    try:
        client.wait_connected(client.maps)
        mark = proc.mark()
        client.maps.publish(label_grid(occupancy_of(partial), (60, 0)))  # a SLAM grid where labels go
        line = proc.wait_line('input_format:=occupancy', start=mark)
        assert 'fastmap/semantic_map: data: labels must be in -1..16, got -1..100' in line, line
        assert 'occupancy grid (0 free, 100 occupied)' in line and 'occupancy_topic' in line, line
    finally:
        client.close()
        proc.kill()
    domain = fresh_domain()
    client = Client(domain, input_topic='map', layer_inputs=[layer_topic('chair')], outputs=('completed_map',))
    proc = start_completer(tmp_path / 'occ', 'input_format:=occupancy', 'threads:=1', 'backend:=torch',
                           domain=domain)
    try:
        client.wait_connected(client.maps)
        client.maps.publish(label_grid(occupancy_of(partial), (61, 0)))
        client.inbox['completed_map'].wait(lambda m: stamp_of(m) == (61, 0))
        odom = category_grid(partial, 1, (62, 0))
        odom.header.frame_id = 'odom'
        client.wait_connected(client.layer_pubs[layer_topic('chair')])
        mark = proc.mark()
        client.layer_pubs[layer_topic('chair')].publish(odom)
        line = proc.wait_line("header.frame_id 'odom' differs from the map's 'map'", start=mark)
        assert 'fastmap/semantic_map/chair: ' in line, line
        # nothing lost: the next good layer completes again
        mark = client.inbox['completed_map'].mark()
        client.layer_pubs[layer_topic('chair')].publish(category_grid(partial, 1, (63, 0)))
        client.inbox['completed_map'].wait(lambda m: stamp_of(m) == (61, 0), mark)
    finally:
        client.close()
        proc.kill()
