"""scripts/node_navbench.py: navbench's episodes through the installed node as a child process, on two
small generated homes (no shared data), so the script cannot rot unnoticed."""
import importlib.util
import json
import math
import os

import numpy as np
import pytest

from fastmap_ros.completion.goal_pose import cell_to_world, world_to_cell
from fastmap_ros.tools import navbench
from fastmap_ros.worlds.homes import synthetic_home
from msg_adapters import GridInfo

_path = os.path.join(os.path.dirname(__file__), '..', 'scripts', 'node_navbench.py')
_spec = importlib.util.spec_from_file_location('node_navbench', _path)
node_navbench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(node_navbench)


def test_robot_pose_convention_matches_the_nodes_cells():
    """The pose the script publishes for a cell is the node's cell_to_world of it (a grid at the
    origin, no rotation), and the node's world_to_cell brings it back."""
    info = GridInfo(160, 120, navbench.RES)
    for cell in [(0, 0), (37, 100), (119, 159)]:
        x, y = node_navbench.cell_pose(cell)
        assert np.allclose((x, y), cell_to_world(info, *cell)[:2])
        assert np.allclose(world_to_cell(info, x, y), cell)
        assert node_navbench.to_cell(x, y) == cell


@pytest.mark.timeout(300)
def test_two_episodes_through_the_installed_node(tmp_path, capsys):
    worlds = [navbench.World(f'home{s}', synthetic_home(s, 120, 160)[0]) for s in (0, 1)]
    out = tmp_path / 'node_navbench.json'
    # backend torch: auto would export ONNX graphs into this test's empty cache
    assert node_navbench.main(['--episodes', '2', '--node-param', 'threads:=1', '--node-param', 'backend:=torch',
                               '--timeout', '60', '--compare', '--json', str(out)], worlds=worlds) == 0
    report = json.loads(out.read_text())
    assert report['episodes'] == 2
    for policy in ('node', 'fbe'):
        m = report['results'][policy]
        assert m['episodes'] == 2 and all(math.isfinite(m[k]) for k in ('SR', 'SPL', 'DTS', 'path_m'))
        assert 0 <= m['SPL'] <= m['SR'] <= 100 and m['DTS'] >= 0
    node = report['node']
    answers = node['answers']
    # every decision answered: a fresh goal pose stamped like its map, a held-back one, or state none
    assert 'timeout' not in answers
    assert answers.get('fresh', 0) + answers.get('reused', 0) + answers.get('none', 0) == node['decisions']
    assert answers.get('fresh', 0) >= 2  # each episode's first decision gets a pose of its own
    assert sum(node['ends'].values()) == 2
    assert node['robot_pose'] == {'used': node['decisions']}  # never stale, off the map or in another frame
    # the node's own plan is navbench's in-process plan of the same map
    compare = node['compare']
    assert compare['decisions'] == node['decisions']
    assert compare['same_cell'] == compare['same_state'] == compare['both_posed']
    assert report['node_params']['backend_in_use'] == 'torch' and report['node_params']['threads'] == 1
    assert node['node_exit'] == 0
    printed = capsys.readouterr().out
    assert '| policy | SR | SPL | DTS m | mean path m | episodes |' in printed
    assert '| node |' in printed and '| fbe |' in printed


def home_with_a_near_doorway():
    """A 16 m hall; 4-5 m from the start a doorway into a 3 x 3 m room with the bed, out of sight
    from the hall; at the far end a big furnished room, the kind of unseen space the prior likes."""
    chair, couch, bed = 1, 2, 4
    layers = np.zeros((16, 260, 560), bool)
    layers[0, 120:140, 100:420] = True
    layers[0, 60:120, 180:240] = True
    layers[0, 118:122, 180:240] = False
    layers[0, 118:122, 200:220] = True  # the doorway, 1 m wide
    layers[bed, 65:85, 215:238] = True
    layers[0, 20:240, 420:550] = True
    for y in range(40, 230, 45):
        for x in range(440, 540, 40):
            layers[couch if (x + y) % 3 else chair, y:y + 10, x:x + 12] = True
    layers[0] &= ~layers[1:].any(0)
    return navbench.World('doorway', layers), bed


@pytest.mark.timeout(300)
def test_the_installed_node_takes_the_near_doorway_before_the_far_room():
    """The goal 4 m away behind a doorway, a far room the prior likes: the robot driven to the
    installed node's goal pose finds the goal within nearest frontier's path + 20%."""
    world, bed = home_with_a_near_doorway()
    start = (130, 145)
    episodes = [navbench.Episode(0, bed, start, float(world.success_field(bed)[start]))]
    (fbe,) = navbench.run_policy('fbe', [world], episodes)
    agents, stats, _ = node_navbench.run_with_node({'threads': '1', 'backend': 'torch'}, [world], episodes,
                                                   navbench.SENSE_M, 60.0, False)
    (guided,) = agents
    assert fbe.success and guided.success, stats
    assert guided.travelled <= 1.2 * fbe.travelled, (guided.travelled, fbe.travelled)
    assert guided.own_cell_poses == 0  # the node never sent it to where it stood
