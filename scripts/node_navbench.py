#!/usr/bin/env python3
"""navbench's object-goal episodes driven through the INSTALLED `completer` node, as a user meets it:
the node runs as a child process (lib/fastmap_ros/completer, found through the venv's ament index)
with its defaults plus any --node-param, and this process is an outside rclpy client on a ROS
domain of its own that talks to it over DDS.

    .venv/bin/python scripts/node_navbench.py --dataset procthor --split val --episodes 5 \\
        --node-param threads:=1

Per episode (navbench's episodes, robot and metrics: fastmap_ros.tools.navbench):

- the goal category's layer name (from the node's latched fastmap/layers) goes to fastmap/goal;
- at each decision the robot's pose (PoseStamped, frame 'map', x = (col + 0.5) * 0.05,
  y = (row + 0.5) * 0.05: the grid's origin at 0, 0, no rotation) goes to fastmap/robot_pose, then
  the robot's whole partial label grid to fastmap/semantic_map, both with a fresh stamp;
- the answer is the fastmap/goal_status stamped like that map (the node publishes one with each
  completion): `goal_pose_sent` true -> the fastmap/goal_pose with the same stamp (a fresh pose);
  false -> the node held the pose back (its hysteresis, goal_pose_min_change_m): the last pose it
  sent is the answer (a reused pose); state `none` -> no pose. The pose becomes a grid cell
  (goal_pose.world_to_cell) and the robot moves up to 2 m towards it (Agent.move_to);
- the episode ends as navbench's run_policy ends it: success, the budget, no pose, or stuck (a move
  of 0 m).

Between episodes the goal is cleared first: a goal state `none` resets the node's hysteresis, and
the new episode's first map goes out before its goal, because a goal change makes the node complete
its latest map again with the new goal, which here is the previous episode's map (another floor),
and the pose that completion sends would be what later poses of the new episode are compared with.

Policies: `node` (the above) and `fbe` (navbench's nearest frontier, in this process, on the same
episodes: the reference row). --compare also plans every node decision in this process as navbench's
`fastmap` policy does (MapCompleter on torch, whole map) and says how often the node's own plan
(goal_status x, y, before the hysteresis) lands on the same cell.

The node sends a held-back pose once the robot stands within goal_pose_min_change_m of the pose
it sent last (goal_pose.pose_is_news). Before that rule a robot that had reached its goal pose often
got no new one (the next plan lay within 0.5 m of the pose it stood on) and its episode ended stuck:
5 of 5 Gibson val episodes and 2 of 5 ProcTHOR val ones, when this script was written.
"""
import argparse
import fcntl
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.srv import GetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

# the client's side (navbench's worlds, episodes and robot) from this source tree, as the other scripts
# do: the installed package has no params/splits.yaml where training/splits.py looks for it. The
# node under test is always the installed executable.
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from fastmap_ros import settings  # noqa: E402
from fastmap_ros.completion.goal_pose import ScoreWeights, SETTING_FIELDS, world_to_cell  # noqa: E402
from fastmap_ros.tools import navbench  # noqa: E402
from fastmap_ros.tools.bag_player import stamp_of, TopicLog  # noqa: E402
from msg_adapters import fill_grid, GridInfo  # noqa: E402

POLICIES = ('node', 'fbe')
FRAME = 'map'
NODE_NAME = 'completer'
# read back from the running node and printed with the table
SHOWN_PARAMS = ('threads', 'backend', 'goal_likelihood', 'context_decoder', 'window_overlap', 'goal_gain_m',
                'goal_gain_radius_m', 'goal_gain_stat', 'goal_path_weight', 'goal_commit_m', 'goal_guided_track_m',
                'goal_pose_min_change_m',
                'robot_pose_timeout_s')
RELIABLE_LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
DOMAIN_LOCKS = os.path.join(tempfile.gettempdir(), 'fastmap_ros_test_domains')  # shared with the tests
START_TIMEOUT_S = 120.0
NO_POSE = {'none': 'no pose', 'reused': 'no pose', 'timeout': 'timeout'}  # why an episode ended without one
_domain_lock = []  # the open lock file of this process's domain (held until exit)


def claim_domain() -> int:
    """A ROS domain 1..101 that no other process on this host holds (the tests' flock files)."""
    os.makedirs(DOMAIN_LOCKS, exist_ok=True)
    taken = int(os.environ.get('ROS_DOMAIN_ID') or 0)
    for k in range(101):
        domain = 1 + (os.getpid() + k) % 101
        lock = open(os.path.join(DOMAIN_LOCKS, f'{domain}.lock'), 'a')
        try:
            if domain == taken:
                raise OSError('the domain of this shell')
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        _domain_lock.append(lock)
        return domain
    raise RuntimeError('no free ROS domain on this host')


def cell_pose(cell) -> tuple:
    """(row, col) -> (x, y) of the cell's centre in the map frame of a grid at the origin."""
    return (cell[1] + 0.5) * navbench.RES, (cell[0] + 0.5) * navbench.RES


class CompleterProcess:
    """lib/fastmap_ros/completer as a child process, its output in a log file."""

    def __init__(self, params, domain: int, workdir: str):
        exe = Path(sys.prefix) / 'lib' / 'fastmap_ros' / NODE_NAME
        if not exe.exists():
            raise SystemExit(f'{exe} missing: install the package (pip install --no-deps .)')
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=os.path.join(workdir, 'log'),
                   AMENT_PREFIX_PATH=sys.prefix, PYTHONUNBUFFERED='1', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
        env.pop('PYTHONPATH', None)
        self.log_path = os.path.join(workdir, 'completer.log')
        args = [str(exe), '--ros-args'] + [a for p in params for a in ('-p', p)]
        with open(self.log_path, 'w') as log:
            self.proc = subprocess.Popen(args, cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT)

    def log_tail(self, lines: int = 30) -> str:
        with open(self.log_path) as f:
            return ''.join(f.readlines()[-lines:])

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


class Answer:
    """The node's answer to one map: kind 'fresh' (a goal_pose stamped like the map), 'reused' (none
    sent: the last one stands), 'none' (goal state none) or 'timeout'; cell: where to drive or None."""

    def __init__(self, kind, cell=None, status=None):
        self.kind, self.cell, self.status = kind, cell, status or {}

    @property
    def plan_cell(self):
        """The node's own plan (goal_status x, y, whether sent or held back) as a cell, or None."""
        if 'x' not in self.status:
            return None
        return to_cell(self.status['x'], self.status['y'])


def to_cell(x: float, y: float) -> tuple:
    row, col = world_to_cell(GridInfo(1, 1, navbench.RES), x, y)
    return int(round(row)), int(round(col))


class NodeClient:
    """An rclpy node in the child's domain: goal, robot pose and map publishers, logs of goal_pose,
    goal_status, layers and diagnostics; spun by an executor thread of its own."""

    def __init__(self, domain: int, timeout: float):
        self.timeout = timeout
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node('node_navbench_user', context=self.context)
        pub = self.node.create_publisher
        self.goal_pub = pub(String, '/fastmap/goal', RELIABLE_LATCHED)
        self.pose_pub = pub(PoseStamped, '/fastmap/robot_pose', 10)
        self.map_pub = pub(OccupancyGrid, '/fastmap/semantic_map', 10)
        self.poses = TopicLog(self.node, '/fastmap/goal_pose', PoseStamped, RELIABLE_LATCHED)
        self.status = TopicLog(self.node, '/fastmap/goal_status', String, RELIABLE_LATCHED)
        self.layers = TopicLog(self.node, '/fastmap/layers', String, RELIABLE_LATCHED)
        self.diagnostics = TopicLog(self.node, '/diagnostics', DiagnosticArray, 10)
        self.goal = ''
        self.last_cell = None  # the last goal pose the node sent in this episode
        self._last_ns = 0
        self.last_stamp = None  # of the latest map sent (the node's latest map)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def wait_ready(self, proc: CompleterProcess) -> list:
        """-> the node's layer names, once it listens to maps, goals and robot poses."""
        deadline = time.monotonic() + START_TIMEOUT_S
        for pub in (self.map_pub, self.goal_pub, self.pose_pub):  # robot pose: the node's type probe
            while pub.get_subscription_count() == 0:
                if proc.proc.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit(f'the node did not subscribe {pub.topic_name}:\n{proc.log_tail()}')
                time.sleep(0.05)
        return json.loads(self.layers.wait(timeout=START_TIMEOUT_S).data)['layers']

    def _stamp(self):
        ns = max(self.node.get_clock().now().nanoseconds, self._last_ns + 1)
        self._last_ns = ns
        self.last_stamp = ns // 10**9, ns % 10**9
        return self.last_stamp

    def _wait_status(self, pred, start: int):
        try:
            return json.loads(self.status.wait(lambda m: pred(json.loads(m.data)), start, self.timeout).data)
        except AssertionError:
            return None

    def set_goal(self, name: str, stamp=None) -> dict:
        """Publish a goal; -> the goal_status of the completion it causes (the latest map again) when
        the node has a map (stamp: that map's), else None at once."""
        start = self.status.mark()
        self.goal_pub.publish(String(data=name))
        self.goal = name
        if stamp is None:
            return None
        return self._wait_status(lambda s: s['goal'] == name and tuple(s['stamp']) == stamp, start)

    def send_state(self, agent):
        """Publish the robot pose and its partial map with one fresh stamp; -> (stamp, goal_status
        of that map or None, the goal_pose log's mark before it)."""
        stamp = self._stamp()
        marks = self.status.mark(), self.poses.mark()
        pose = PoseStamped()
        pose.header.frame_id = FRAME
        pose.header.stamp.sec, pose.header.stamp.nanosec = stamp
        pose.pose.position.x, pose.pose.position.y = cell_pose(agent.pos)
        pose.pose.orientation.w = 1.0
        labels = agent.partial_labels()
        info = GridInfo(labels.shape[1], labels.shape[0], navbench.RES, frame_id=FRAME, stamp=stamp)
        self.pose_pub.publish(pose)
        self.map_pub.publish(fill_grid(OccupancyGrid(), info, labels))
        return stamp, self._wait_status(lambda s: tuple(s['stamp']) == stamp, marks[0]), marks[1]

    def begin(self, agent, goal_name: str) -> Answer:
        """An episode's first decision: clear the goal left from the episode before, send the first
        map with no goal, then the goal (see the module's docstring)."""
        self.last_cell = None
        if self.goal:
            if self.set_goal('', self.last_stamp) is None:
                return Answer('timeout')
        stamp, status, pose_mark = self.send_state(agent)
        if status is None:
            return Answer('timeout')
        return self._answer(stamp, self.set_goal(goal_name, stamp), pose_mark)

    def decide(self, agent) -> Answer:
        stamp, status, pose_mark = self.send_state(agent)
        return self._answer(stamp, status, pose_mark)

    def _answer(self, stamp, status, pose_mark) -> Answer:
        if status is None:
            return Answer('timeout')
        if status['state'] == 'none':
            return Answer('none', None, status)
        if status['goal_pose_sent']:
            try:
                msg = self.poses.wait(lambda m: stamp_of(m) == stamp, pose_mark, self.timeout)
            except AssertionError:
                return Answer('timeout', None, status)
            self.last_cell = to_cell(msg.pose.position.x, msg.pose.position.y)
            return Answer('fresh', self.last_cell, status)
        return Answer('reused', self.last_cell, status)

    def parameters(self, names) -> dict:
        """The node's values of these parameters (its get_parameters service)."""
        client = self.node.create_client(GetParameters, f'/{NODE_NAME}/get_parameters')
        try:
            if not client.wait_for_service(timeout_sec=self.timeout):
                return {}
            future = client.call_async(GetParameters.Request(names=list(names)))
            deadline = time.monotonic() + self.timeout
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.01)
            values = future.result().values if future.done() else []
            return {n: parameter_value_to_python(v) for n, v in zip(names, values)}
        finally:
            self.node.destroy_client(client)

    def diagnostic(self, key: str):
        """The value of key in the node's latest diagnostics, or None."""
        with self.diagnostics.cond:
            latest = self.diagnostics.msgs[-20:]
        for msg in reversed(latest):
            for status in msg.status:
                for kv in status.values:
                    if kv.key == key:
                        return kv.value
        return None

    def close(self):
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5.0)


def run_node(client, layer_names, worlds, episodes, sense_m, compare=None, noise='clean', seed=0):
    """navbench's episodes, one after another, through the node; -> ([Agent], stats dict).
    compare: (MapCompleter, ScoreWeights) to plan every decision in-process as navbench does;
    noise: the perception noise of the maps sent (navbench --noise; the same per episode)."""
    agents, answers, ends, robot_use, matches = [], Counter(), Counter(), Counter(), []
    for k, e in enumerate(episodes):
        agent = navbench.Agent(worlds[e.world], e, sense_m=sense_m,
                               perceived=navbench.perceived(worlds[e.world], noise, (seed, k)))
        answer = client.begin(agent, layer_names[e.goal])
        while True:
            answers[answer.kind] += 1
            robot_use[answer.status.get('robot_pose', 'no status')] += 1
            navbench.remember(agent)  # the node's memory of poses, for the in-process plan
            if compare is not None and answer.status:
                matches.append(_match(agent, answer, *compare))
            state = (answer.status or {}).get('state')
            if state == 'exploring' and answer.cell is not None and answer.cell == tuple(agent.pos):
                agent.own_cell_poses += 1
            agent.target = answer.cell if state == 'exploring' else None
            agent.seen_target = answer.cell if state == 'seen' else None
            agent.plans += 1
            moved = agent.move_to(answer.cell) if answer.cell is not None else 0.0
            agent.stuck = agent.stuck + 1 if moved == 0.0 else 0  # as navbench's agents
            if answer.cell is None or agent.stuck >= navbench.MAX_STUCK and not agent.done:
                agent.done = True
                ends[NO_POSE.get(answer.kind, answer.kind) if answer.cell is None
                     else f'stuck ({answer.kind} pose)'] += 1
            elif agent.done:
                ends['success' if agent.success else 'budget'] += 1
            if agent.done:
                break
            answer = client.decide(agent)
        agents.append(agent)
    stats = {'decisions': sum(answers.values()), 'answers': dict(answers), 'ends': dict(ends),
             'robot_pose': dict(robot_use)}
    if matches:
        same = [m for m in matches if m is not None]
        stats['compare'] = {'decisions': len(matches), 'both_posed': len(same),
                            'same_cell': sum(d == 0 for d, _ in same),
                            'same_state': sum(s for _, s in same),
                            'mean_distance_m': float(np.mean([d for d, _ in same])) if same else None}
    return agents, stats


def _match(agent, answer, completer, weights):
    """(distance m between the node's plan and navbench's in-process plan, same state) or None when
    one of them has no pose."""
    plan = navbench._plans('fastmap', [agent], completer, weights, 0)[0]
    cell = answer.plan_cell
    if plan.pose is None or cell is None:
        return None
    distance = math.hypot(plan.pose.row - cell[0], plan.pose.col - cell[1]) * navbench.RES
    return distance, plan.goal_seen == (answer.status['state'] == 'seen')


def typed(name: str, text: str):
    """A --node-param value as the setting's type (for the in-process comparison's settings)."""
    default = settings.default(name) if name in settings.BY_NAME else text
    if isinstance(default, bool):
        return text.lower() == 'true'
    return type(default)(text)


def node_params(ap, items) -> dict:
    params = {}
    for item in items:
        name, sep, value = item.partition(':=')
        if not sep or not name:
            ap.error(f'--node-param {item!r}: NAME:=VALUE')
        params[name] = value
    return params


# the command line: navbench's episode choices, then the node's
OPTIONS = (
    ('--dataset', dict(choices=('gibson', 'procthor'), default='gibson')),
    ('--split', dict(choices=('test', 'val'), default='val')),
    ('--data', dict(default=None, help=f'maps .npz (default: {navbench.DATA})')),
    ('--episodes', dict(type=int, default=20)),
    ('--seed', dict(type=int, default=0)),
    ('--variation', dict(choices=tuple(navbench.VARIATIONS), default='default',
                         help="navbench's variations (python -m fastmap_ros navbench --help)")),
    ('--policies', dict(default=','.join(POLICIES), help=f'one or more of {",".join(POLICIES)}')),
    ('--noise', dict(choices=navbench.NOISE_LEVELS, default='clean',
                     help='perception noise of the maps every policy gets (navbench --noise)')),
    ('--node-param', dict(action='append', default=[], metavar='NAME:=VALUE',
                          help='a parameter of the node (repeatable), e.g. threads:=1')),
    ('--timeout', dict(type=float, default=60.0, help='seconds to wait for each answer of the node')),
    ('--compare', dict(action='store_true',
                       help="also plan each node decision in-process as navbench's fastmap policy does")),
    ('--json', dict(default=None, help='write the metrics and decision counts to this file')),
)


def main(argv=None, worlds=None):
    """worlds: navbench Worlds to use instead of the dataset's split (tests)."""
    ap = argparse.ArgumentParser(prog='scripts/node_navbench.py', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    for flag, kwargs in OPTIONS:
        ap.add_argument(flag, **kwargs)
    args = ap.parse_args(argv)
    params = node_params(ap, args.node_param)
    policies = [p.strip() for p in args.policies.split(',') if p.strip()]
    if not policies or set(policies) - set(POLICIES):
        ap.error(f'--policies: one or more of {", ".join(POLICIES)}')
    source = 'given worlds'
    if worlds is None:
        worlds = navbench.load_worlds(args.dataset, args.split, args.data)
        source = f'{args.dataset} {args.split}'
    categories, min_start, max_start, sense_m = navbench.VARIATIONS[args.variation]
    episodes = navbench.make_episodes(worlds, args.episodes, args.seed, navbench.CATEGORIES[categories],
                                      min_start, max_start)
    results, seconds, stats, shown = {}, {}, {}, {}
    for policy in policies:
        t0 = time.perf_counter()
        if policy == 'fbe':
            agents = navbench.run_policy('fbe', worlds, episodes, sense_m=sense_m, noise=args.noise, seed=args.seed)
        else:
            agents, stats, shown = run_with_node(params, worlds, episodes, sense_m, args.timeout, args.compare,
                                                 args.noise, args.seed)
        seconds[policy] = time.perf_counter() - t0
        results[policy] = navbench.metrics(agents)
    print(f'{source} ({args.variation}, noise {args.noise}): {len(episodes)} episodes on {len(worlds)} maps, '
          f'seed {args.seed}; '
          f'node parameters given: {" ".join(f"{k}:={v}" for k, v in params.items()) or "none"}')
    if shown:
        print('node parameters in use: ' + ' '.join(f'{k}={v}' for k, v in shown.items()))
    print(navbench.table(results))
    print("exploring poses on the agent's own cell: " + ', '.join(f"{p} {m['own_cell_poses']}"
                                                                  for p, m in results.items()))
    if stats:
        print(f"node decisions: {stats['decisions']}, answers {stats['answers']}; episode ends "
              f"{stats['ends']}; robot pose in goal_status {stats['robot_pose']}")
        if 'compare' in stats:
            print(f"node plan vs navbench's in-process plan: {stats['compare']}")
    print('seconds: ' + ', '.join(f'{p} {s:.0f}' for p, s in seconds.items()))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'results': results, 'seconds': seconds, 'node': stats, 'node_params': shown,
                       'episodes': len(episodes)}, f, indent=1)
    return 0


def run_with_node(params, worlds, episodes, sense_m, timeout, compare, noise='clean', seed=0):
    """Start the node, run the episodes through it, stop it; -> ([Agent], stats, node parameters)."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    domain = claim_domain()
    with tempfile.TemporaryDirectory(prefix='node_navbench_') as workdir:
        proc = CompleterProcess([f'{k}:={v}' for k, v in params.items()], domain, workdir)
        client = None
        try:
            client = NodeClient(domain, timeout)
            layer_names = client.wait_ready(proc)
            comparison = None
            if compare:
                from fastmap_ros.completion.completer import MapCompleter
                values = {k: typed(k, v) for k, v in params.items() if k in SETTING_FIELDS}
                comparison = (MapCompleter(threads=1, backend='torch'), ScoreWeights().with_settings(values))
            agents, stats = run_node(client, layer_names, worlds, episodes, sense_m, comparison, noise, seed)
            shown = client.parameters(SHOWN_PARAMS)
            shown['backend_in_use'] = client.diagnostic('backend')
            shown['maps_dropped'] = client.diagnostic('maps_dropped')
            if stats['answers'].get('timeout'):
                print(f'the node did not answer in time; its log ends:\n{proc.log_tail()}', file=sys.stderr)
        finally:
            if client is not None:
                client.close()
            code = proc.stop()
        stats['node_exit'] = code
    return agents, stats, shown


if __name__ == '__main__':
    sys.exit(main())
